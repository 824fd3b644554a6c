# The actuator's control (docs/haptic.md): trajectories, the PIV + feed-forward controller
# and the simulated closed loop. The safety supervisor is a library of its own
# (control/safety/) that never sees the controller.
add_subdirectory(safety)

add_library(nf_control
  trajectory.cpp
  controller.cpp
  sim_loop.cpp
)
target_include_directories(nf_control PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_control PUBLIC nf_safety nf_haptic Eigen3::Eigen tomlplusplus::tomlplusplus PRIVATE nf_warnings)
