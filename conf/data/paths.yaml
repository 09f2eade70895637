# eval.py's data: only where the image benchmarks live (no training data module).
#   data.root: dataset root; data.index: index folder (null: data.root). See data/README.md.
root: null
index: null
# on-disk match cache of the image benchmarks (MatchedPairs cache_dir; null: none), one
# folder per matcher configuration: a comparison or a rerun matches each pair once
match_cache: ~/.cache/twoview/matches
# built LightGlue match cache of rendered rooms (benchmark=rendered_lg reads <dir>/test);
# scripts/build_match_cache.py writes it
match_cache_dir: ~/.cache/twoview/match_cache/rendered_lg
