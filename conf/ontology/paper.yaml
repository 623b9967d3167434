# The paper's ontology ("Where are the Keys?", Datasets section and its footnotes).
# rooms:          room type -> furniture classes that can be mapped there (C_map)
# targets:        target class -> furniture it can spawn near (the hidden model P is
#                 drawn per environment over exactly these pairs)
# unseen_targets: classes never used in training or pre-training, with their own
#                 spawn rules (Table 2 / Fig. 6 of the paper). Comments say whether a
#                 class is meant to be semantically near a training class or not.
name: paper
rooms:
  kitchen: [kitchen-table, fridge, microwave, drawers, oven, cabinet, chair, benchtop]
  bedroom: [bed, bedside, wardrobe, cabinet, chair]
  living room: [sofa, armchair, TV, dining-table]
  office: [desk, shelf, chair]
targets:
  knife: [kitchen-table, benchtop, drawers, dining-table]
  fork: [kitchen-table, benchtop, drawers, dining-table]
  spoon: [kitchen-table, benchtop, drawers, dining-table]
  bowl: [kitchen-table, benchtop, drawers, dining-table]
  cup: [kitchen-table, benchtop, drawers, desk, dining-table]
  glass: [kitchen-table, benchtop, drawers, dining-table]
  milk: [kitchen-table, fridge]
  beer: [kitchen-table, fridge, dining-table]
  apple: [fridge]
  juice: [fridge]
  oranges: [fridge]
  pillow: [bed, sofa]
  t-shirt: [bed, wardrobe, cabinet]
  pants: [bed, wardrobe, cabinet]
  jacket: [wardrobe, chair]
  socks: [wardrobe, cabinet]
  glasses: [bedside, desk, sofa, armchair]
  keys: [bedside, desk, sofa, armchair, TV]
  book: [bedside, shelf, sofa]
  remote: [sofa, armchair, TV]
unseen_targets:
  # near a training class and placed alike
  butter: [kitchen-table, fridge]            # ~ milk
  yoghurt: [fridge]                          # ~ milk, juice
  cheese: [fridge]                           # ~ milk
  wine: [kitchen-table, fridge, dining-table]  # ~ beer
  plate: [kitchen-table, benchtop, drawers, dining-table]  # ~ bowl
  mug: [kitchen-table, benchtop, drawers, desk, dining-table]  # ~ cup
  banana: [fridge]                           # ~ apple, oranges
  shirt: [bed, wardrobe, cabinet]            # ~ t-shirt
  jeans: [bed, wardrobe, cabinet]            # ~ pants
  coat: [wardrobe, chair]                    # ~ jacket
  blanket: [bed, sofa]                       # ~ pillow
  magazine: [bedside, shelf, sofa]           # ~ book
  wallet: [bedside, desk, sofa, armchair, TV]  # ~ keys
  sunglasses: [bedside, desk, sofa, armchair]  # ~ glasses
  # deliberately not near any training class (or near one that lives elsewhere)
  cellphone: [bedside, desk, sofa]           # the paper's failure case
  laptop: [desk, sofa, dining-table]
  medicine: [bedside, cabinet, drawers]
  umbrella: [wardrobe, shelf]
