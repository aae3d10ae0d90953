"""Grasp simulation: the gripper, the MJX trial, its C-MuJoCo reference, seeds and labelling.

Modules: ``gripper`` (MjSpec hand), ``settings`` (TrialSettings), ``model`` (trial model + static
scene), ``trial`` (MJX trial, unbatched), ``reference`` (C MuJoCo trial + multiprocessing runner),
``seeds`` (antipodal seeds, perturbations, balanced sets), ``label`` (sharded labelling job),
``primitives`` (hand-built convex test objects), ``cli`` (``dggn label``), ``multi`` (many scenes
per MJX call, early exit), ``collide`` (merged collision calls, contact caps), ``warp`` (the trial
on MJX's Warp implementation), ``executor`` (planned grasps executed in the trial).
"""
