"""Vehicle models: the exact longitudinal integrator, IDM car following, MOBIL lane choice, lane-change motion."""
