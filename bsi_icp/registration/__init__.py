"""Non-rigid registration: alignment, correspondences, the baseline ARAP ICP and bsi-ICP."""
