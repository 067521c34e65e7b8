"""Isaac-Gym-style NBV tasks and their registry. Imported as ``gennbv_warp.tasks``."""
