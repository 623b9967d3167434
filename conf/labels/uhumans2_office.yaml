# Hydra label space 'uhumans2_office': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/uhumans2_office_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: uhumans2_office
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: unknown
  1: air_vent
  2: books
  3: floor
  4: ceiling_light
  5: chair
  6: bench
  7: couch
  8: stairs
  9: cabinet
  10: computer
  11: lamp
  12: painting
  13: plant
  14: sign
  15: stairs
  16: desk
  17: cubicle
  18: trashcan
  19: wall
  20: human
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      unknown: null  # table
      air vent: null  # no word vector
      books: book  # table
      floor: null  # table
      ceiling light: null  # no word vector
      chair: chair  # table
      bench: bench  # own word
      couch: sofa  # table
      stairs: null  # table
      cabinet: cabinet  # table
      computer: computer  # own word
      lamp: lamp  # own word
      painting: null  # table
      plant: plant  # own word
      sign: null  # no word vector
      desk: desk  # table
      cubicle: null  # no word vector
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
