# Label map for Hydra / Kimera 3D scene graphs (python -m keys_rl.maps_io convert, keys_rl.world.maps.dsg).
# Copy it, edit it, pass it with --labels PATH (or labels=PATH in Python).
#
# classes: scene-graph object label -> keys_rl landmark class. A label is the name the scene graph's
#   labelspace gives an object's semantic_label (Hydra writes the labelspace into the file), or the
#   integer label itself where the file has no labelspace (`5: chair`). Names match by their word
#   tokens, so `chest_of_drawers`, `chest of drawers` and `Chest-Of-Drawers` are one key.
#   A class may be an ontology class (it gets the ontology's spawn rules) or any other word with a
#   vector (an extra class); `null` drops the label (no landmark: walls, floors, doors, ...).
#   A label not listed is kept as a landmark of its own name (an extra class; it needs a word vector).
# rooms: room label (labelspace name or the room node's name) -> room name of the poses under it.
#
# The defaults cover the MP3D (mpcat40) and the ADE20K names that Hydra's label spaces use, mapped to
# the paper ontology (conf/ontology/paper.yaml). A label mapped to a *target* class (books -> book) is a
# known instance of that target (keys_rl/world/spawn.py: env.instance_stays).
# This table is also the paper ontology's table of Hydra's label spaces by name (conf/labels/<space>.yaml,
# written by scripts/hydra_label_spaces.py: rerun it after editing this file).
name: hydra
classes:
  # the paper ontology's furniture
  refrigerator: fridge
  fridge: fridge
  freezer: fridge
  microwave: microwave
  oven: oven
  stove: oven
  cooker: oven
  counter: benchtop
  countertop: benchtop
  kitchen island: benchtop
  chest of drawers: drawers
  drawers: drawers
  dresser: drawers
  cabinet: cabinet
  cupboard: cabinet
  chair: chair
  swivel chair: chair
  stool: chair
  table: dining-table
  dining table: dining-table
  coffee table: dining-table
  kitchen table: kitchen-table
  bed: bed
  nightstand: bedside
  bedside table: bedside
  night table: bedside
  wardrobe: wardrobe
  closet: wardrobe
  sofa: sofa
  couch: sofa
  armchair: armchair
  seating: armchair
  tv monitor: TV
  tv: TV
  television: TV
  television receiver: TV
  desk: desk
  shelving: shelf
  shelf: shelf
  bookshelf: shelf
  bookcase: shelf
  # ADE20K names that Hydra's ade20k_full label space cuts to their first word
  coffee: dining-table       # coffee table
  kitchen: benchtop          # kitchen island
  # the paper ontology's targets seen as objects: known instances
  books: book
  # coarse labels (a category, not one kind of thing): dropped. The hidden spawn model has no row for
  # them, and the word names no place a target would be.
  furniture: null
  appliance: null
  appliances: null
  thing: null
  things: null
  stuff: null
  structure: null
  storage: null
  deformable: null
  wall decoration: null
  decor: null
  clothes: null
  apparel: null
  flora: null
  food: null
  vehicle: null
  animal: null
  dynamic nonhuman: null
  # people: not landmarks
  human: null
  humans: null
  person: null
  # structure and stuff: not landmarks
  wall: null
  floor: null
  ceiling: null
  door: null
  window: null
  windowpane: null
  curtain: null
  blinds: null
  stairs: null
  column: null
  beam: null
  railing: null
  board panel: null
  lighting: null
  light: null
  picture: null
  painting: null
  poster: null
  misc: null
  objects: null
  void: null
  unlabeled: null
  unknown: null
rooms:
  living room: living room
  livingroom: living room
  lounge: living room
  kitchen: kitchen
  bedroom: bedroom
  office: office
  study: office
