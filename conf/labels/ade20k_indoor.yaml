# Hydra label space 'ade20k_indoor': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/ade20k_indoor_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: ade20k_indoor
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: Unknown
  1: Wall
  2: Floor
  3: Ceiling
  4: Door
  5: Stairs
  6: Structure
  7: Shelf
  8: Plant
  9: Bed
  10: Storage
  11: Table
  12: Chair
  13: Wall_Decoration
  14: Couch
  15: Light
  16: Appliance
  17: Thing
  18: Deformable
  19: Dynamic_NonHuman
  20: Human
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      unknown: null  # table
      wall: null  # table
      floor: null  # table
      ceiling: null  # table
      door: null  # table
      stairs: null  # table
      structure: null  # table
      shelf: shelf  # table
      plant: plant  # own word
      bed: bed  # table
      storage: null  # table
      table: dining-table  # table
      chair: chair  # table
      wall decoration: null  # table
      couch: sofa  # table
      light: null  # table
      appliance: null  # table
      thing: null  # table
      deformable: null  # table
      dynamic nonhuman: null  # table
      human: null  # table
    rooms:
      living room: living room
      livingroom: living room
      lounge: living room
      kitchen: kitchen
      bedroom: bedroom
      office: office
      study: office
