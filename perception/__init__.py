"""cavshield.perception: synthetic camera + LIDAR, lane net, pillar detector, fusion, pruning (torch)."""
