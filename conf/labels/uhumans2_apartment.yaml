# Hydra label space 'uhumans2_apartment': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/uhumans2_apartment_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: uhumans2_apartment
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: unknown
  1: appliance
  2: books
  3: floor
  4: ceiling
  5: chair
  6: vase
  7: couch
  8: plant
  9: furniture
  10: computer
  11: lamp
  12: painting
  13: plant
  14: bed
  15: stairs
  16: table
  17: screens
  18: trashcan
  19: wall
  20: human
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      unknown: null  # table
      appliance: null  # table
      books: book  # table
      floor: null  # table
      ceiling: null  # table
      chair: chair  # table
      vase: vase  # own word
      couch: sofa  # table
      plant: plant  # own word
      furniture: null  # table
      computer: computer  # own word
      lamp: lamp  # own word
      painting: null  # table
      bed: bed  # table
      stairs: null  # table
      table: dining-table  # table
      screens: null  # no word vector
      trashcan: null  # no word vector
      wall: null  # table
      human: null  # table
    rooms:
      living room: living room
      livingroom: living room
      lounge: living room
      kitchen: kitchen
      bedroom: bedroom
      office: office
      study: office
