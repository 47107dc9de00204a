# The thesis-like arena: a 3 x 4 m building with three rooms (drawn at 1 cm per pixel).
# Room A (3 x 2 m) at the bottom; rooms B and C (1.5 x 2 m) above it; doorways 0.8 m wide.
# The building's outer corner is at (0, 0) in the map frame.
image: arena.png
resolution: 0.01
origin: [-0.2, -0.2, 0.0]
