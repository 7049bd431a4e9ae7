"""The pure core: the wave transform, loss, link, robots, the control step, forces, energy, the config
tree, the message contract and the offline simulator. No Zenoh, MCAP, Viser or argparse here."""
