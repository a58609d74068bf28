# A tiny pipeline of test-only toy stages, used by CI to produce a store for check_store.py.
seed: 7
stages:
  sample:
    kind: toy_sample
    params: {units: 4, rows: 25}
  square:
    kind: toy_map
    inputs: {source: sample}
    params: {scale: 2.0, units: 3}
