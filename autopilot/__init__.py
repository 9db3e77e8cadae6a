"""The autopilot: allocation and the vectoring controller of the paper (Section III), pose
references and, later, flight modes, failsafes and parameters."""
