"""Controllers for quadsim: linear MPC per subsystem, offset-free tracking, nonlinear MPC."""
