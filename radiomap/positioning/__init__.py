"""UE positioning: LoS maximum likelihood (``los``), alignment to a known BS (``alignment``). Robust
snapshot SLAM moved to :mod:`radiomap.slam`."""
