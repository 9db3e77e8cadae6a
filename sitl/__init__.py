"""The launcher and one-process scenarios: wires plant and autopilot together."""
