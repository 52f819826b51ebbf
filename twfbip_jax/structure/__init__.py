"""What is simulated: coordinates, rigs, the `Model`, initial states and the output table."""
