# No recorded data: the simulated tasks (monte_carlo, disturbance_mc) need none.
kind: none
