# Hydra label space 'ade20k_mp3d': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/ade20k_mp3d_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: ade20k_mp3d
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: void
  1: wall
  2: floor
  3: chair
  4: door
  5: table
  6: picture
  7: cabinet
  8: cushion
  9: window
  10: sofa
  11: bed
  12: curtain
  13: chest_of_drawers
  14: plant
  15: sink
  16: stairs
  17: ceiling
  18: toilet
  19: stool
  20: towel
  21: mirror
  22: tv_monitor
  23: shower
  24: column
  25: bathtub
  26: counter
  27: fireplace
  28: lighting
  29: railing
  30: shelving
  31: blinds
  32: seating
  33: board_panel
  34: furniture
  35: appliances
  36: clothes
  37: objects
  38: misc
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      void: null  # table
      wall: null  # table
      floor: null  # table
      chair: chair  # table
      door: null  # table
      table: dining-table  # table
      picture: null  # table
      cabinet: cabinet  # table
      cushion: cushion  # own word
      window: null  # table
      sofa: sofa  # table
      bed: bed  # table
      curtain: null  # table
      chest of drawers: drawers  # table
      plant: plant  # own word
      sink: sink  # own word
      stairs: null  # table
      ceiling: null  # table
      toilet: toilet  # own word
      stool: chair  # table
      towel: towel  # own word
      mirror: mirror  # own word
      tv monitor: TV  # table
      shower: shower  # own word
      column: null  # table
      bathtub: bathtub  # own word
      counter: benchtop  # table
      fireplace: fireplace  # own word
      lighting: null  # table
      railing: null  # table
      shelving: shelf  # table
      blinds: null  # table
      seating: armchair  # table
      board panel: null  # table
      furniture: null  # table
      appliances: null  # table
      clothes: null  # table
      objects: null  # table
      misc: null  # table
    rooms:
      living room: living room
      livingroom: living room
      lounge: living room
      kitchen: kitchen
      bedroom: bedroom
      office: office
      study: office
