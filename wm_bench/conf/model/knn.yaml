# K nearest neighbours, the Argoverse "NN" baseline (spec/predictors.md 3.3): the K nearest stored
# training futures of the normalised delta history. Fitted: one pass over the train split.
name: knn
_target_: wm_bench.models.knn.KNearestNeighbors
num_modes: 6
social: false
knn_exact: false          # true: brute-force search (the reference); false: the reduced index
standardize: false
probabilities: uniform    # uniform (the release) | distance
shortlist: 64
target_recall: 0.95
neighbor_radius: 50.0
max_neighbors: 32
seed: 0
batch_size: 1024
sample: {max_neighbors: 0, max_lanes: 0}
