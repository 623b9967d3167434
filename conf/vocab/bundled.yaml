# Bundled GloVe-6B-50d subset (keys_rl/data/glove50.npz, 50-d): offline, no download.
# Covers the household word list and every class of conf/ontology/*.yaml.
source: bundled
path: null            # null: the bundled table; or another .npz with arrays `words` and `vectors`
preprocess: center    # raw | center | unit (center: chosen by measurement, see README "Word vectors: which source")
cache_dir: ~/.cache/keys_rl/vectors
