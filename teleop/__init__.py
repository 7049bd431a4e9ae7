"""teleop: bilateral teleoperation with wave variables under data loss (see README.md for the layout)."""
