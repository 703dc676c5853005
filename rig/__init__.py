"""nancy-rig: hardware-in-the-loop rig for interaction control (Li, NUS 2013)."""
