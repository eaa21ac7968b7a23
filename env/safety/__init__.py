"""Safety inside the simulator: the shield hook, the proven shield on it, the ground-truth audit, collisions."""
