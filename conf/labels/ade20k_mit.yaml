# Hydra label space 'ade20k_mit': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/ade20k_mit_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: ade20k_mit
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: unknown
  1: sky
  2: tree
  3: water
  4: ground
  5: grass
  6: sand
  7: sidewalk
  8: dock
  9: road
  10: path
  11: vehicle
  12: building
  13: shelter
  14: signal
  15: rock
  16: fence
  17: boat
  18: sign
  19: hill
  20: bridge
  21: wall
  22: floor
  23: ceiling
  24: door
  25: stairs
  26: pole
  27: rail
  28: structure
  29: window
  30: surface
  31: flora
  32: flower
  33: bed
  34: box
  35: storage
  36: barrel
  37: bag
  38: basket
  39: seating
  40: flag
  41: decor
  42: light
  43: appliance
  44: trash
  45: bicycle
  46: food
  47: clothes
  48: thing
  49: animal
  50: human
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      unknown: null  # table
      sky: null  # no word vector
      tree: null  # no word vector
      water: water  # own word
      ground: null  # no word vector
      grass: null  # no word vector
      sand: null  # no word vector
      sidewalk: null  # no word vector
      dock: null  # no word vector
      road: null  # no word vector
      path: null  # no word vector
      vehicle: null  # table
      building: null  # no word vector
      shelter: null  # no word vector
      signal: null  # no word vector
      rock: null  # no word vector
      fence: null  # no word vector
      boat: null  # no word vector
      sign: null  # no word vector
      hill: null  # no word vector
      bridge: null  # no word vector
      wall: null  # table
      floor: null  # table
      ceiling: null  # table
      door: null  # table
      stairs: null  # table
      pole: null  # no word vector
      rail: rail  # own word
      structure: null  # table
      window: null  # table
      surface: null  # no word vector
      flora: null  # table
      flower: null  # no word vector
      bed: bed  # table
      box: box  # own word
      storage: null  # table
      barrel: null  # no word vector
      bag: bag  # own word
      basket: basket  # own word
      seating: armchair  # table
      flag: null  # no word vector
      decor: null  # table
      light: null  # table
      appliance: null  # table
      trash: trash  # own word
      bicycle: bicycle  # own word
      food: null  # table
      clothes: null  # table
      thing: null  # table
      animal: null  # table
      human: null  # table
    rooms:
      living room: living room
      livingroom: living room
      lounge: living room
      kitchen: kitchen
      bedroom: bedroom
      office: office
      study: office
