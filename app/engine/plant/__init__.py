"""The rig as a plant: pneumatic reservoirs, valves, backflow actuators, parameters, and the realism of a simulated rig."""
