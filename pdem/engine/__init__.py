"""The time loop: the Simulation (state and the order of one step; simulation), its stability
checks (monitor), the run loop and its schedule (driver), the state by id and checkpoint glue
(state), the start-up check (startcheck, impacts), particle generation and pour insertion."""
