# kornia's LoFTR (random weights unless `weights` names a checkpoint; nothing is downloaded).
# weights: official LoFTR checkpoint ({'state_dict': {'matcher.*'}}) or a kornia state dict.
# border_removal: 2 cells (MegaDepth), 0 for the ScanNet eval; config indoor for ScanNet.
# tau = [coarse confidence, coarse-descriptor L2, coarse-descriptor cosine distance, fine std]
_target_: twoview.models.matchers.LoFTRMatcher
config: outdoor
coarse_threshold: 0.2
border_removal: 2
weights: null
