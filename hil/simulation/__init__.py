"""Offline closed-loop simulation of the ET-ACC stack: simulator, the
indices of (72), plots like the paper's Figures 2-8 and the paper's tables."""
