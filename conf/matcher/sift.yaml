# OpenCV SIFT at OpenCV's default detector settings, Lowe's ratio test 0.8, mutual NN.
# tau = [1 - ratio, descriptor L2, descriptor cosine distance, keypoint scale (px)]
_target_: twoview.models.matchers.SIFTMatcher
max_keypoints: 4096
ratio: 0.8
mutual: true
n_octave_layers: 3
contrast_threshold: 0.04
edge_threshold: 10.0
sigma: 1.6
