"""Shared by the plant, the autopilot and the bridge: frames and rotation math, vehicle parameters
(later the message schema and topic table). Imports none of them."""
