"""keys_rl.world."""

from keys_rl.world.ontology import POSE_TOKEN, ONTOLOGY_DIR, OntologyError, Ontology, as_ontology
from keys_rl.world.vocab import UnknownWordError, WordVectors, household_words
from keys_rl.world.vector_sources import VOCAB_DEFAULTS, VectorFileNotFoundError, load_vectors, read_vec
from keys_rl.world.class_table import class_vectors
from keys_rl.world.generator import WorldConfig, generate_layouts, sample_spawn_model, environment
from keys_rl.world.maps import FORMAT, VERSION, MapFormatError, SemanticMap, from_generated, from_networkx, load_map, save_map
from keys_rl.world.spawn import SpawnSampler, draw_until_any, landmark_probs, oracle_paper, oracle_prob, presence_probs

__all__ = ['FORMAT', 'MapFormatError', 'ONTOLOGY_DIR', 'Ontology', 'OntologyError', 'as_ontology', 'POSE_TOKEN', 'SemanticMap', 'UnknownWordError', 'VERSION', 'VOCAB_DEFAULTS', 'VectorFileNotFoundError', 'WordVectors', 'WorldConfig', 'class_vectors', 'environment', 'from_generated', 'from_networkx', 'generate_layouts', 'household_words', 'load_map', 'load_vectors', 'read_vec', 'sample_spawn_model', 'save_map']
