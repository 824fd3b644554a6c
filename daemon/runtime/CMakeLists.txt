# nailforced: the daemon's runtime (threads, rings, pairing, estimator thread, recorder,
# server, run state) and its executable. docs/daemon.md, docs/protocol.md.
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)

# The socket protocol's framing and request validation alone (unit tests, fuzz_protocol).
add_library(nf_protocol request_parse.cpp)
target_include_directories(nf_protocol PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_protocol PUBLIC nlohmann_json::nlohmann_json PRIVATE nf_warnings)

add_library(nf_runtime
  log.cpp
  config.cpp
  control_loop.cpp
  estimator_thread.cpp
  model_slot.cpp
  file_probe.cpp
  recorder.cpp
  recorder_file.cpp
  output_files.cpp
  event_loop.cpp
  server.cpp
  memory_lock.cpp
  preview.cpp
  daemon.cpp
  daemon_setup.cpp
  daemon_reload.cpp
  daemon_status.cpp
  daemon_commands.cpp
)
target_include_directories(nf_runtime PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_runtime
  PUBLIC nf_protocol nf_estimator nf_direction nf_force nf_camera nlohmann_json::nlohmann_json Threads::Threads
         PkgConfig::SYSTEMD
  PRIVATE nf_warnings)

# The haptic path on the control thread and the calibration run, stage by stage
# (docs/calibration.md; calibration_run.h).
target_sources(nf_runtime PRIVATE
  haptic_path.cpp
  calibration.cpp
  calibration_config.cpp
  calibration_request.cpp
  calibration_prechecks.cpp
  calibration_ticks.cpp
  calibration_fit.cpp
  calibration_session.cpp
)

# main.cpp is the composition root: the runtime and the sim rig meet only here
# (drivers/sim_world.h; scripts/layers.txt).
add_executable(nailforced main.cpp)
target_link_libraries(nailforced PRIVATE nf_runtime nf_sim_rig nf_warnings)

# The CLI's daemon subcommands (daemon/cli/daemon_commands.cpp) join the `nailforce` tool.
target_sources(nailforce PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/../cli/daemon_commands.cpp)
