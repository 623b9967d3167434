# Hydra label space 'tesse_cd_apartment': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/tesse_cd_apartment_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: tesse_cd_apartment
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: Unknown
  1: Fridge
  2: Books
  3: Floor
  4: Ceiling
  5: Chair
  6: Vase
  7: Couch
  8: Trees
  9: Drawer
  10: Objects
  11: Lamp
  12: Painting
  13: Plants
  14: Bed
  15: Stairs
  16: Table
  17: Screens
  18: Bin
  19: Wall
  20: Humans
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      unknown: null  # table
      fridge: fridge  # table
      books: book  # table
      floor: null  # table
      ceiling: null  # table
      chair: chair  # table
      vase: vase  # own word
      couch: sofa  # table
      trees: null  # no word vector
      drawer: null  # no word vector
      objects: null  # table
      lamp: lamp  # own word
      painting: null  # table
      plants: null  # no word vector
      bed: bed  # table
      stairs: null  # table
      table: dining-table  # table
      screens: null  # no word vector
      bin: bin  # own word
      wall: null  # table
      humans: null  # table
    rooms:
      living room: living room
      livingroom: living room
      lounge: living room
      kitchen: kitchen
      bedroom: bedroom
      office: office
      study: office
