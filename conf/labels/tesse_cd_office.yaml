# Hydra label space 'tesse_cd_office': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/tesse_cd_office_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: tesse_cd_office
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: Unknown
  1: Ventilation/Piping
  2: Small office objects
  3: Large static wall furniture
  4: Large office objects
  5: Floor
  6: Celing
  7: Jail cell
  8: Bathroom
  9: Bedroom
  10: Shelving
  11: Chairs
  12: Walls
  13: Doors
  14: Elevator
  15: Signs
  16: Lighting
  17: Humans
  18: Railing
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      unknown: null  # table
      ventilation/piping: null  # no word vector
      small office objects: null  # no word vector
      large static wall furniture: null  # no word vector
      large office objects: null  # no word vector
      floor: null  # table
      celing: null  # no word vector
      jail cell: null  # no word vector
      bathroom: bathroom  # own word
      bedroom: bedroom  # own word
      shelving: shelf  # table
      chairs: null  # no word vector
      walls: null  # no word vector
      doors: null  # no word vector
      elevator: null  # no word vector
      signs: null  # no word vector
      lighting: null  # table
      humans: null  # table
      railing: null  # table
    rooms:
      living room: living room
      livingroom: living room
      lounge: living room
      kitchen: kitchen
      bedroom: bedroom
      office: office
      study: office
