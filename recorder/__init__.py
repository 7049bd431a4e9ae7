"""The recorder (``teleop record``): everything on the bus into one MCAP file (:mod:`teleop.recorder.node`)."""
