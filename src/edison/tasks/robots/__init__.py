"""The MuJoCo robot design tasks (Swimmer, 2D Locomotion, 3D Locomotion, Gap Crosser)."""
