"""Translations of apexdp_opt.SpeedProblem into solver formulations (convex: Clarabel; NLP: IPOPT)."""
