# fastText (or word2vec) text vectors, the paper's choice: wiki-news-300d-1M.vec from
# fasttext.cc, unzipped. Usage: vocab=fasttext vocab.path=/data/wiki-news-300d-1M.vec
# The file is streamed once; the needed rows are cached as .npz under cache_dir.
source: fasttext
path: null            # required: the .vec file
preprocess: center    # raw | center | unit (center: chosen by measurement, see README "Word vectors: which source")
cache_dir: ~/.cache/keys_rl/vectors
