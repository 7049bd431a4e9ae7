"""The log layer: MCAP writing and reading, the simulator's log, Foxglove topics, provenance."""
