# Hydra label space 'uhumans2_subway': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/uhumans2_subway_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: uhumans2_subway
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: unknown
  1: vending_machine
  3: floor
  4: ceiling
  6: unknown
  7: bench
  8: train
  10: phone
  11: lamp
  14: sign
  15: stairs
  18: trashcan
  19: wall
  20: human
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      unknown: null  # table
      vending machine: null  # no word vector
      floor: null  # table
      ceiling: null  # table
      bench: bench  # own word
      train: null  # no word vector
      phone: phone  # own word
      lamp: lamp  # own word
      sign: null  # no word vector
      stairs: null  # table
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
