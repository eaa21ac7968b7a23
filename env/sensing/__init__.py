"""What a CAV knows: its own sensors, the V2V broadcasts it receives, and the observation vector built from both."""
