# The offline pipeline shared by the CLI's import / fit / validate / predict / report.
add_library(nf_offline
  offline/pipeline.cpp
  offline/plot.cpp
  offline/report.cpp
  offline/resolution.cpp
  offline/tracking.cpp
)
target_include_directories(nf_offline PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_offline PUBLIC nf_session nf_estimator Threads::Threads PRIVATE nf_warnings)

# The one client of the daemon's sockets (daemon/client/), for cli/ and view/.
add_library(nf_client client/connection.cpp)
target_include_directories(nf_client PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_client PUBLIC nlohmann_json::nlohmann_json PRIVATE nf_warnings)

add_executable(nailforce cli/main.cpp cli/atlas_commands.cpp)
target_link_libraries(nailforce PRIVATE nf_offline nf_direction nf_client CLI11::CLI11 nf_warnings)
# The sim rig (daemon/sim/): the daemon's simulated world behind drivers/sim_world.h, linked
# into nailforced by its composition root only, never by the runtime library.
add_library(nf_sim_rig sim/sim_rig.cpp sim/plant_contact.cpp sim/rig_world.cpp)
target_include_directories(nf_sim_rig PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_sim_rig PUBLIC nf_settings nf_phantom nf_force tomlplusplus::tomlplusplus
                                         ${OpenCV_LIBS}
                      PRIVATE nf_warnings)

add_subdirectory(runtime)

# Issue 8: the runtime's calibration run links the controller and the offline pipeline (its
# sources: daemon/runtime/CMakeLists.txt); `nailforce calibrate`.
target_link_libraries(nf_runtime PUBLIC nf_control nf_offline)
target_sources(nailforce PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/cli/calibrate_command.cpp)

# Issue 10: `nailforce view` (docs/view.md).
add_subdirectory(view)
