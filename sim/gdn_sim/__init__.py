"""GDN simulation: procedural and random_urdfs objects, rendered partial views, and the PyBullet
floating-hand physics test."""
