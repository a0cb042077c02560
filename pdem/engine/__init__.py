"""The time loop: the Simulation (state and the order of one step), its start-up check,
particle generation and pour insertion."""
