# MAGSAC++ on pixel points with K passed in (the strongest OpenCV configuration for E)
_target_: twoview.estimators.build
name: magsac_px
