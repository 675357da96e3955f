"""A tenant's own objects: meshes and point clouds read from their files, repaired, decomposed for collision,
fitted with a superquadric, and grasped in simulation as the superquadrics are."""
