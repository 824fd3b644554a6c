# The safety supervisor: hard limits on every commanded force, independent of the
# controller (no include of control/, checked by scripts/check-layers). Its unit tests
# link it alone.
add_library(nf_safety supervisor.cpp)
target_include_directories(nf_safety PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_safety PUBLIC nf_haptic Eigen3::Eigen tomlplusplus::tomlplusplus PRIVATE nf_warnings)
