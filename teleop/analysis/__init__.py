"""Offline analysis on the simulator and on logs: sweeps, replay, plots and figures."""
