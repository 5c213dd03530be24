"""From a Session to 1D signals along the spine: the spatial grid, the force signal, the ultrasound signal."""
