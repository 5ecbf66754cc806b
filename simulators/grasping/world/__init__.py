"""What is on the table: object sets (procedural and from files), meshes, the scene latent z and
the pybullet world built from it."""
