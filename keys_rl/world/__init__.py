"""keys_rl.world: everything upstream of the env, in the order data flows.

The ontology (rooms, furniture, targets and their allowed furniture), the word vectors of
its classes, the map generator with the hidden spawn model of each environment id, the
spawn law and its exact posteriors, and map files (format, parser, converters).
"""

from keys_rl.world.ontology import ONTOLOGY_DIR, POSE_TOKEN, Ontology, OntologyError, as_ontology
from keys_rl.world.vocab import UnknownWordError, WordVectors, household_words
from keys_rl.world.vector_sources import VOCAB_DEFAULTS, VectorFileNotFoundError, load_vectors, read_vec
from keys_rl.world.class_table import class_vectors, match_class_vectors
from keys_rl.world.generator import WorldConfig, environment, generate_layouts, sample_spawn_model
from keys_rl.world.spawn import (SpawnSampler, draw_until_any, landmark_probs, map_oracle_scores, oracle_paper, oracle_prob,
                                presence_probs)
from keys_rl.world.maps import (FORMAT, VERSION, MapFormatError, SemanticMap, from_generated, from_networkx, load_map,
                                save_map)
from keys_rl.world.plausibility import format_plausibility, plausibility, plausible_poses
from keys_rl.world.visibility import visible_from

__all__ = ["FORMAT", "MapFormatError", "ONTOLOGY_DIR", "Ontology", "OntologyError", "POSE_TOKEN", "SemanticMap",
           "SpawnSampler", "UnknownWordError", "VERSION", "VOCAB_DEFAULTS", "VectorFileNotFoundError",
           "WordVectors", "WorldConfig", "as_ontology", "class_vectors", "draw_until_any", "environment",
           "format_plausibility", "from_generated", "from_networkx", "generate_layouts", "household_words",
           "landmark_probs", "load_map", "load_vectors", "map_oracle_scores", "match_class_vectors", "oracle_paper",
           "oracle_prob",
           "plausibility", "plausible_poses", "presence_probs", "read_vec", "sample_spawn_model", "save_map", "visible_from"]
