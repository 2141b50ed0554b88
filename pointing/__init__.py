"""pointing: from an instruction and the fixed camera image to a target pixel and a 3D waypoint."""
