# nf_settings: the one reader of TOML settings tables (common/settings.h), used by every
# driver role, the daemon's configuration and the sim rig. Depends on toml++ and Eigen only.
add_library(nf_settings STATIC ${CMAKE_CURRENT_SOURCE_DIR}/settings.cpp)
target_include_directories(nf_settings PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_settings PUBLIC Eigen3::Eigen tomlplusplus::tomlplusplus PRIVATE nf_warnings)
