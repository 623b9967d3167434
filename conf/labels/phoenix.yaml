# Hydra label space 'phoenix': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/phoenix_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: phoenix
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: dirt
  1: sand
  2: grass
  3: tree
  4: pole
  5: water
  6: sky
  7: vehicle
  8: container
  9: asphalt
  10: gravel
  11: building
  12: mulch
  13: rock-bed
  14: log
  15: bicycle
  16: person
  17: fence
  18: bush
  19: sign
  20: rock
  21: bridge
  22: concrete
  23: picnic-table
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      dirt: null  # no word vector
      sand: null  # no word vector
      grass: null  # no word vector
      tree: null  # no word vector
      pole: null  # no word vector
      water: water  # own word
      sky: null  # no word vector
      vehicle: null  # table
      container: null  # no word vector
      asphalt: null  # no word vector
      gravel: null  # no word vector
      building: null  # no word vector
      mulch: null  # no word vector
      rock bed: null  # no word vector
      log: null  # no word vector
      bicycle: bicycle  # own word
      person: null  # table
      fence: null  # no word vector
      bush: null  # no word vector
      sign: null  # no word vector
      rock: null  # no word vector
      bridge: null  # no word vector
      concrete: null  # no word vector
      picnic table: null  # no word vector
    rooms:
      living room: living room
      livingroom: living room
      lounge: living room
      kitchen: kitchen
      bedroom: bedroom
      office: office
      study: office
