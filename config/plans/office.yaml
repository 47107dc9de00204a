# A 12 x 8 m office floor as a user might draw it (2 cm per pixel): a corridor along the
# middle, four rooms below it (3 m wide), three above (4 m wide), doorways 0.9 m wide, and
# a door between the two right-hand lower rooms. The outer corner is at (0, 0).
image: office.png
resolution: 0.02
origin: [-0.2, -0.2, 0.0]
