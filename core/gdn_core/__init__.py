"""GDN core: SO(3)×R³ diffusion math and the Franka Panda gripper model, in NumPy (torch-free)."""
