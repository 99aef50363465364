"""mannequin: control stack of a shape-changing robotic mannequin shoulder."""
