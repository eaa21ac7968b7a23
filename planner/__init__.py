"""cavshield.planner: recurrent safe actor-critic, baselines, training / evaluation and the CLI."""
