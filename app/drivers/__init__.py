"""Hardware interface: drivers that read sensor frames and write actuator frames (DESIGN.md, ros2_control style)."""
