# eval.py's data: only where the image benchmarks live (no training data module).
#   data.root: dataset root; data.index: index folder (null: data.root). See data/README.md.
root: null
index: null
