# Hydra label space 'ade20k_full': label ids -> names from MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf,
# config/label_spaces/ade20k_full_label_space.yaml; the classes per ontology by the rule of
# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by
# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).
name: ade20k_full
source: MIT-SPARK/Hydra@2e58a35baea629eee8838409771876acff015daf
names:
  0: wall
  1: building
  2: sky
  3: floor
  4: tree
  5: ceiling
  6: road
  7: bed
  8: windowpane
  9: grass
  10: cabinet
  11: sidewalk
  12: person
  13: earth
  14: door
  15: table
  16: mountain
  17: plant
  18: curtain
  19: chair
  20: car
  21: water
  22: painting
  23: sofa
  24: shelf
  25: house
  26: sea
  27: mirror
  28: rug
  29: field
  30: armchair
  31: seat
  32: fence
  33: desk
  34: rock
  35: wardrobe
  36: lamp
  37: bathtub
  38: railing
  39: cushion
  40: base
  41: box
  42: column
  43: signboard
  44: chest
  45: counter
  46: sand
  47: sink
  48: skyscraper
  49: fireplace
  50: refrigerator
  51: grandstand
  52: path
  53: stairs
  54: runway
  55: case
  56: pool
  57: pillow
  58: screen_door
  59: stairway
  60: river
  61: bridge
  62: bookcase
  63: blind
  64: coffee
  65: toilet
  66: flower
  67: book
  68: hill
  69: bench
  70: countertop
  71: stove
  72: palm
  73: kitchen
  74: computer
  75: swivel
  76: boat
  77: bar
  78: arcade
  79: hovel
  80: bus
  81: towel
  82: light
  83: truck
  84: tower
  85: chandelier
  86: awning
  87: streetlight
  88: booth
  89: television
  90: airplane
  91: dirt
  92: apparel
  93: pole
  94: land
  95: bannister
  96: escalator
  97: ottoman
  98: bottle
  99: buffet
  100: poster
  101: stage
  102: van
  103: ship
  104: fountain
  105: conveyer
  106: canopy
  107: washer
  108: plaything
  109: swimming
  110: stool
  111: barrel
  112: basket
  113: waterfall
  114: tent
  115: bag
  116: minibike
  117: cradle
  118: oven
  119: ball
  120: food
  121: step
  122: tank
  123: trade
  124: microwave
  125: pot
  126: animal
  127: bicycle
  128: lake
  129: dishwasher
  130: screen
  131: blanket
  132: sculpture
  133: hood
  134: sconce
  135: vase
  136: traffic
  137: tray
  138: ashcan
  139: fan
  140: pier
  141: crt
  142: plate
  143: monitor
  144: bulletin
  145: shower
  146: radiator
  147: glass
  148: clock
  149: flag
ontologies:
  paper:  # the name table conf/labels/hydra.yaml
    classes:
      wall: null  # table
      building: null  # no word vector
      sky: null  # no word vector
      floor: null  # table
      tree: null  # no word vector
      ceiling: null  # table
      road: null  # no word vector
      bed: bed  # table
      windowpane: null  # table
      grass: null  # no word vector
      cabinet: cabinet  # table
      sidewalk: null  # no word vector
      person: null  # table
      earth: null  # no word vector
      door: null  # table
      table: dining-table  # table
      mountain: null  # no word vector
      plant: plant  # own word
      curtain: null  # table
      chair: chair  # table
      car: car  # own word
      water: water  # own word
      painting: null  # table
      sofa: sofa  # table
      shelf: shelf  # table
      house: null  # no word vector
      sea: null  # no word vector
      mirror: mirror  # own word
      rug: rug  # own word
      field: null  # no word vector
      armchair: armchair  # table
      seat: null  # no word vector
      fence: null  # no word vector
      desk: desk  # table
      rock: null  # no word vector
      wardrobe: wardrobe  # table
      lamp: lamp  # own word
      bathtub: bathtub  # own word
      railing: null  # table
      cushion: cushion  # own word
      base: null  # no word vector
      box: box  # own word
      column: null  # table
      signboard: null  # no word vector
      chest: chest  # own word
      counter: benchtop  # table
      sand: null  # no word vector
      sink: sink  # own word
      skyscraper: null  # no word vector
      fireplace: fireplace  # own word
      refrigerator: fridge  # table
      grandstand: null  # no word vector
      path: null  # no word vector
      stairs: null  # table
      runway: null  # no word vector
      case: null  # no word vector
      pool: null  # no word vector
      pillow: pillow  # own word
      screen door: null  # no word vector
      stairway: null  # no word vector
      river: null  # no word vector
      bridge: null  # no word vector
      bookcase: shelf  # table
      blind: null  # no word vector
      coffee: dining-table  # table
      toilet: toilet  # own word
      flower: null  # no word vector
      book: book  # own word
      hill: null  # no word vector
      bench: bench  # own word
      countertop: benchtop  # table
      stove: oven  # table
      palm: null  # no word vector
      kitchen: benchtop  # table
      computer: computer  # own word
      swivel: null  # no word vector
      boat: null  # no word vector
      bar: null  # no word vector
      arcade: null  # no word vector
      hovel: null  # no word vector
      bus: null  # no word vector
      towel: towel  # own word
      light: null  # table
      truck: null  # no word vector
      tower: null  # no word vector
      chandelier: null  # no word vector
      awning: null  # no word vector
      streetlight: null  # no word vector
      booth: null  # no word vector
      television: TV  # table
      airplane: null  # no word vector
      dirt: null  # no word vector
      apparel: null  # table
      pole: null  # no word vector
      land: null  # no word vector
      bannister: null  # no word vector
      escalator: null  # no word vector
      ottoman: ottoman  # own word
      bottle: bottle  # own word
      buffet: null  # no word vector
      poster: null  # table
      stage: null  # no word vector
      van: null  # no word vector
      ship: null  # no word vector
      fountain: null  # no word vector
      conveyer: null  # no word vector
      canopy: null  # no word vector
      washer: null  # no word vector
      plaything: null  # no word vector
      swimming: null  # no word vector
      stool: chair  # table
      barrel: null  # no word vector
      basket: basket  # own word
      waterfall: null  # no word vector
      tent: tent  # own word
      bag: bag  # own word
      minibike: null  # no word vector
      cradle: null  # no word vector
      oven: oven  # table
      ball: ball  # own word
      food: null  # table
      step: null  # no word vector
      tank: null  # no word vector
      trade: null  # no word vector
      microwave: microwave  # table
      pot: pot  # own word
      animal: null  # table
      bicycle: bicycle  # own word
      lake: null  # no word vector
      dishwasher: dishwasher  # own word
      screen: null  # no word vector
      blanket: blanket  # own word
      sculpture: null  # no word vector
      hood: null  # no word vector
      sconce: null  # no word vector
      vase: vase  # own word
      traffic: null  # no word vector
      tray: tray  # own word
      ashcan: null  # no word vector
      fan: fan  # own word
      pier: null  # no word vector
      crt: null  # no word vector
      plate: plate  # own word
      monitor: monitor  # own word
      bulletin: null  # no word vector
      shower: shower  # own word
      radiator: radiator  # own word
      glass: glass  # own word
      clock: clock  # own word
      flag: null  # no word vector
    rooms:
      living room: living room
      livingroom: living room
      lounge: living room
      kitchen: kitchen
      bedroom: bedroom
      office: office
      study: office
