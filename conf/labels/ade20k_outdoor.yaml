# Hydra label space 'ade20k_outdoor': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/ade20k_outdoor_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: ade20k_outdoor
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: Unknown
  1: Sky
  2: Tree
  3: Water
  4: Ground
  5: Sidewalk
  6: Road
  7: Vehicle
  8: Building
  9: Signal
  10: Rock
  11: Fence
  12: Boat
  13: Sign
  14: Slope
  15: Bridge
  16: Wall
  17: Floor
  18: Ceiling
  19: Door
  20: Stairs
  21: Structure
  22: Window
  23: Shelf
  24: Plant
  25: Bed
  26: Storage
  27: Table
  28: Chair
  29: Wall_Decoration
  30: Couch
  31: Light
  32: Appliance
  33: Thing
  34: Deformable
  35: Dynamic_NonHuman
  36: Human
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      unknown: null  # table
      sky: null  # no word vector
      tree: null  # no word vector
      water: water  # own word
      ground: null  # no word vector
      sidewalk: null  # no word vector
      road: null  # no word vector
      vehicle: null  # table
      building: null  # no word vector
      signal: null  # no word vector
      rock: null  # no word vector
      fence: null  # no word vector
      boat: null  # no word vector
      sign: null  # no word vector
      slope: null  # no word vector
      bridge: null  # no word vector
      wall: null  # table
      floor: null  # table
      ceiling: null  # table
      door: null  # table
      stairs: null  # table
      structure: null  # table
      window: null  # table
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
