"""Built-in sprl environments (point_mass, maze, pick_and_place, stump_tracks)."""
