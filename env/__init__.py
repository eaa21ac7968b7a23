"""cavshield.env: vectorised multi-agent highway simulator, V2V layer, scenarios and metrics."""
