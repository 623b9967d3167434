# Hydra label space 'kitti_360': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/kitti_360_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: kitti_360
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: unlabeled
  1: ego_vehicle
  2: rectification
  3: out
  4: static
  5: dynamic
  6: ground
  7: road
  8: sidewalk
  9: parking
  10: rail
  11: building
  12: wall
  13: fence
  14: guard
  15: bridge
  16: tunnel
  17: pole
  18: pole_group
  19: traffic_light
  20: traffic_sign
  21: vegetation
  22: terrain
  23: sky
  24: person
  25: rider
  26: car
  27: truck
  28: bus
  29: caravan
  30: trailer
  31: train
  32: motorcycle
  33: bicycle
  34: garage
  35: gate
  36: stop
  37: small_pole
  38: lamp
  39: trash
  40: vending
  41: box
  42: construction
  43: vehicle
  44: object
  45: license
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      unlabeled: null  # table
      ego vehicle: null  # no word vector
      rectification: null  # no word vector
      out: null  # no word vector
      static: null  # no word vector
      dynamic: null  # no word vector
      ground: null  # no word vector
      road: null  # no word vector
      sidewalk: null  # no word vector
      parking: null  # no word vector
      rail: rail  # own word
      building: null  # no word vector
      wall: null  # table
      fence: null  # no word vector
      guard: null  # no word vector
      bridge: null  # no word vector
      tunnel: null  # no word vector
      pole: null  # no word vector
      pole group: null  # no word vector
      traffic light: null  # no word vector
      traffic sign: null  # no word vector
      vegetation: null  # no word vector
      terrain: null  # no word vector
      sky: null  # no word vector
      person: null  # table
      rider: null  # no word vector
      car: car  # own word
      truck: null  # no word vector
      bus: null  # no word vector
      caravan: null  # no word vector
      trailer: null  # no word vector
      train: null  # no word vector
      motorcycle: null  # no word vector
      bicycle: bicycle  # own word
      garage: garage  # own word
      gate: null  # no word vector
      stop: null  # no word vector
      small pole: null  # no word vector
      lamp: lamp  # own word
      trash: trash  # own word
      vending: null  # no word vector
      box: box  # own word
      construction: null  # no word vector
      vehicle: null  # table
      object: null  # no word vector
      license: null  # no word vector
    rooms:
      living room: living room
      livingroom: living room
      lounge: living room
      kitchen: kitchen
      bedroom: bedroom
      office: office
      study: office
