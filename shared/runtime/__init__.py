"""The live runtime: the only layer that imports Zenoh (session and flags, role claims, link watch,
events, signals, the epoch, the ticker) and the loop both sites run."""
