"""UE positioning: LoS maximum likelihood (``los``), alignment to a known BS (``alignment``), robust
snapshot SLAM (``snapshot``)."""
