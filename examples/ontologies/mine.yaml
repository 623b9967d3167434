# A user's ontology for evaluating a policy trained on conf/ontology/paper.yaml (docs/ontologies.md):
# the paper's rooms and training targets, one new furniture class (bookcase) and two new unseen
# targets (passport, toaster) beside six of the paper's. Classes are matched to a checkpoint's
# by name, so their order may differ from paper.yaml; every new name needs a word vector in the
# checkpoint's vocabulary (the bundled table knows keys_rl/data/household_words.txt).
#   python -m keys_rl.evaluate policy=keys_rl/data/generalist.pt env.ontology=examples/ontologies/mine.yaml \
#       eval.env_set=unseen_classes
name: mine
rooms:
  kitchen: [kitchen-table, fridge, microwave, drawers, oven, cabinet, chair, benchtop]
  bedroom: [bed, bedside, wardrobe, cabinet, chair]
  living room: [sofa, armchair, TV, dining-table, bookcase]   # bookcase: new furniture
  office: [desk, shelf, chair, bookcase]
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
  book: [bedside, shelf, sofa, bookcase]
  remote: [sofa, armchair, TV]
unseen_targets:
  butter: [kitchen-table, fridge]                 # the paper's (~ milk)
  wallet: [bedside, desk, sofa, armchair, TV]     # the paper's (~ keys)
  magazine: [bedside, shelf, sofa, bookcase]      # the paper's (~ book), now also on the bookcase
  cellphone: [bedside, desk, sofa]                # the paper's failure case
  medicine: [bedside, cabinet, drawers]           # the paper's
  umbrella: [wardrobe, shelf]                     # the paper's
  passport: [desk, bedside, bookcase]             # new
  toaster: [benchtop, kitchen-table]              # new
