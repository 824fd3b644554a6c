# Control (control/, docs/haptic.md): trajectories, the controller, the closed loop on the
# sim plant with every supervisor rule injected. Pure and seeded, on an exact sim clock.
add_subdirectory(safety)
nf_add_gtest(test_control SOURCES test_trajectory.cpp test_controller.cpp LIBS nf_control)
nf_add_gtest(test_control_loop SOURCES test_closed_loop.cpp test_faults.cpp LIBS nf_control)
