add_subdirectory(client)
nf_add_gtest(test_offline
  SOURCES offline/test_plot.cpp offline/test_tracking.cpp
  LIBS nf_offline)

# The session file must be readable without our code: h5py reads what `nailforce import` wrote.
add_test(NAME session_readable_by_h5py
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/h5py_reads_session.sh $<TARGET_FILE:nailforce> $<TARGET_FILE:nailforce-phantom>)
set_tests_properties(session_readable_by_h5py PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 120)

# The foundation's end-to-end claim: phantom calibration + validation sets, import, fit,
# validate; RMS within the published 002 figures (shear <= 0.3 N, normal <= 0.5 N).
add_test(NAME cli_calibration_end_to_end
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/cli_end_to_end.sh $<TARGET_FILE:nailforce> $<TARGET_FILE:nailforce-phantom>)
set_tests_properties(cli_calibration_end_to_end PROPERTIES TIMEOUT 600)

# Issue 17: dyn on a one-τ classic finger finds one lag cluster (predicts as lag does).
add_test(NAME dyn_single_tau_classic
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/offline/dyn_single_tau.sh $<TARGET_FILE:nailforce> $<TARGET_FILE:nailforce-phantom>)
set_tests_properties(dyn_single_tau_classic PROPERTIES TIMEOUT 300)

add_test(NAME cli_bad_input
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/cli_bad_input.sh $<TARGET_FILE:nailforce>)
set_tests_properties(cli_bad_input PROPERTIES TIMEOUT 120)

# Issue 15: the writing commands on a full disk, a read-only directory, an existing output and
# SIGINT mid-write (docs/cli.md, "Writing files"). 77: the namespace cases could not run.
add_test(NAME cli_hostile_writes
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/cli_hostile_writes.sh $<TARGET_FILE:nailforce> $<TARGET_FILE:nailforce-phantom>)
set_tests_properties(cli_hostile_writes PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 180)
add_subdirectory(runtime)

# Issue 8: the daemon's haptic path on the sim plant, on a ManualClock, publishing into the
# sim rig's contact history.
nf_add_gtest(test_haptic_path
  SOURCES runtime/test_haptic_path.cpp
  LIBS nf_runtime nf_sim_rig)

# Issue 16: the sim rig as the daemon's simulated world, chosen by configuration.
nf_add_gtest(test_sim_world
  SOURCES sim/test_sim_world.cpp
  LIBS nf_sim_rig nf_runtime)

# Issue 8: `nailforce calibrate` end to end on the sim rig (tests/daemon/runtime/test_calibrate.py).
foreach(t test_coarse_run_end_to_end_model_live_and_predictions_track_truth
          test_stop_mid_run_ramps_to_zero_within_100ms_and_lands
          test_sensor_dropout_stops_safely_and_clear_waits_for_the_sensor
          test_exception_in_the_control_path_stops_safely
          test_camera_lost_mid_run_stops_safely_tells_clients_and_recovers
          test_kill9_mid_run_then_resume_appends_to_the_same_session
          test_resume_of_a_session_that_hangs_libhdf5_is_refused_and_the_daemon_lives
          test_permissions_and_malformed_requests)
  add_test(NAME nailforced_calibrate_${t}
    COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/runtime/test_calibrate.py $<TARGET_FILE:nailforced>
            $<TARGET_FILE:nailforce> ${CMAKE_SOURCE_DIR} CalibrateTest.${t})
  set_tests_properties(nailforced_calibrate_${t} PROPERTIES TIMEOUT 120 RUN_SERIAL ON)
endforeach()
# Issue 15: what a calibration run writes, on a read-only or full session directory, with
# names taken, Ctrl-C and SIGTERM (docs/cli.md "Writing files", calibrate).
foreach(t test_read_only_session_dir_is_refused_before_anything_moves
          test_full_disk_mid_run_stops_safely_and_leaves_a_readable_session
          test_a_run_never_replaces_files_its_name_would_take
          test_ctrl_c_on_the_cli_stops_safely_and_exits_130
          test_sigterm_to_the_daemon_mid_run_lands_and_leaves_a_resumable_run)
  add_test(NAME nailforced_calibrate_files_${t}
    COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/runtime/test_calibrate.py $<TARGET_FILE:nailforced>
            $<TARGET_FILE:nailforce> ${CMAKE_SOURCE_DIR} CalibrateFilesTest.${t})
  set_tests_properties(nailforced_calibrate_files_${t} PROPERTIES TIMEOUT 150 RUN_SERIAL ON SKIP_RETURN_CODE 77)
endforeach()
