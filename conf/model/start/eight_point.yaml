# F_0 as in the paper: the gamma_0-weighted 8-point fit on all matches (no hypotheses).
_target_: twoview.models.EightPointStart
