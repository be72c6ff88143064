"""The simulator layer (installed as ``mopa_rl.envs``): everything that imports ManiSkill/SAPIEN."""
