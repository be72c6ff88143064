"""MiniHAB: a download-free household suite mirroring ManiSkill-HAB (Fetch, cameras, 42-D state, 11-D actions)."""
