# a trained ∇-RANSAC scorer + importance-ordered (PROSAC) MAGSAC++ on pixels, 1 px
_target_: twoview.estimators.build
name: gradransac
ckpt: ${ckpt}
threshold_px: 1.0
sampler: prosac
