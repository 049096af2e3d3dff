"""Sequential filters: the nearest-neighbour UE filter and the GM-PHD map filter."""
