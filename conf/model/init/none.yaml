# @package model
# F_0 as in the paper: the gamma_0-weighted 8-point on all matches (no hypotheses).
init: null
