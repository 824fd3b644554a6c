# nailforced end to end: real sockets, NOTIFY_SOCKET, signals, CLI, client examples.
add_executable(nf_watch_c ${CMAKE_SOURCE_DIR}/docs/client-examples/watch.c)
set_target_properties(nf_watch_c PROPERTIES C_STANDARD 11)
target_compile_options(nf_watch_c PRIVATE -Wall -Wextra -Werror)

set(NF_DAEMON_TEST_DIR ${CMAKE_CURRENT_BINARY_DIR}/fixture)
add_test(NAME nailforced_model_fixture
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/make_model.sh $<TARGET_FILE:nailforce> $<TARGET_FILE:nailforce-phantom> ${NF_DAEMON_TEST_DIR})
set_tests_properties(nailforced_model_fixture PROPERTIES FIXTURES_SETUP nailforced_model TIMEOUT 120)

foreach(t ConfigTest NotifyTest ClientsTest ClientExamplesTest RecordingTest LiveLagTest CrashTest ReloadTest
        SocketActivationTest RealtimeCgroupTest SoakTest)
  add_test(NAME nailforced_${t}
    COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_nailforced.py $<TARGET_FILE:nailforced> $<TARGET_FILE:nailforce>
            ${NF_DAEMON_TEST_DIR}/model.h5 $<TARGET_FILE:nf_watch_c> ${CMAKE_SOURCE_DIR} ${t})
  set_tests_properties(nailforced_${t} PROPERTIES FIXTURES_REQUIRED nailforced_model TIMEOUT 120 SKIP_RETURN_CODE 77)
endforeach()
# Live direction classification (issue 4): a small atlas from phantom direction sessions.
add_test(NAME nailforced_atlas_fixture
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/make_atlas.sh $<TARGET_FILE:nailforce> $<TARGET_FILE:nailforce-phantom> ${NF_DAEMON_TEST_DIR})
set_tests_properties(nailforced_atlas_fixture PROPERTIES FIXTURES_SETUP nailforced_atlas TIMEOUT 180)
foreach(t LiveDirectionTest AtlasCommandsTest)
  add_test(NAME nailforced_direction_${t}
    COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_direction_live.py $<TARGET_FILE:nailforced> $<TARGET_FILE:nailforce>
            ${NF_DAEMON_TEST_DIR}/atlas.h5 ${CMAKE_SOURCE_DIR} ${t})
  set_tests_properties(nailforced_direction_${t} PROPERTIES FIXTURES_REQUIRED nailforced_atlas TIMEOUT 180)
endforeach()

# The soak asserts zero lost frames over 40 s: alone, so a parallel build of the test
# fixtures cannot starve it (a 130 ms stall of the estimator overflows its frame queue).
set_tests_properties(nailforced_SoakTest PROPERTIES RUN_SERIAL ON)

# Issue 15 item 10: a phantom session replayed through nailforced (camera and force replay on
# one time base) reproduces its own pairing and `nailforce predict`'s forces. Alone: frames
# are matched by id, but a starved estimator would drop some.
add_test(NAME nailforced_replay
  COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_replay.py $<TARGET_FILE:nailforced> $<TARGET_FILE:nailforce>
          $<TARGET_FILE:nailforce-phantom> ${CMAKE_SOURCE_DIR})
set_tests_properties(nailforced_replay PROPERTIES TIMEOUT 180 RUN_SERIAL ON)

# Access control with real users and groups (as root; skipped otherwise).
add_test(NAME nailforced_AccessTest
  COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_access.py $<TARGET_FILE:nailforced> ${NF_DAEMON_TEST_DIR}/model.h5
          ${CMAKE_SOURCE_DIR} $<TARGET_FILE:nailforce>)
set_tests_properties(nailforced_AccessTest PROPERTIES FIXTURES_REQUIRED nailforced_model TIMEOUT 120 SKIP_RETURN_CODE 77)

# Restart=on-failure and the watchdog under a real systemd user manager (as root; it marks
# /run/systemd/system for its run, so nothing else runs beside it).
add_test(NAME nailforced_systemd_restart
  COMMAND python3 ${CMAKE_SOURCE_DIR}/scripts/systemd-restart-check --nailforced $<TARGET_FILE:nailforced>)
set_tests_properties(nailforced_systemd_restart PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 180 RUN_SERIAL ON)

# The unit files pass systemd's own checks.
add_test(NAME nailforced_unit_verify
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/verify_unit.sh $<TARGET_FILE:nailforced> ${CMAKE_SOURCE_DIR}/systemd/nailforced.service
          ${CMAKE_SOURCE_DIR}/systemd/nailforced-data.socket ${CMAKE_SOURCE_DIR}/systemd/nailforced-control.socket)
set_tests_properties(nailforced_unit_verify PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 60)

# The runtime's hand-offs and pipeline logic, on a ManualClock where time matters.
nf_add_gtest(test_daemon_runtime
  SOURCES test_handoffs.cpp test_pipeline.cpp test_recorder.cpp test_output_files.cpp test_live_path.cpp
  LIBS nf_runtime nf_phantom)

# A whole calibration run in-process on a ManualClock: Calibrator, HapticPath on the sim
# plant, Recorder, the sim rig's finger (docs/calibration.md).
nf_add_gtest(test_calibrator SOURCES test_calibrator.cpp LIBS nf_runtime nf_sim_rig)

# The socket protocol's framing and request validation (daemon/runtime/request_parse.h).
nf_add_gtest(test_request_parse SOURCES test_request_parse.cpp LIBS nf_protocol)

# Issue 10: `nailforce view`, the technician's live page (docs/view.md).
add_test(NAME nailforce_view
  COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_view.py $<TARGET_FILE:nailforced> $<TARGET_FILE:nailforce>
          ${NF_DAEMON_TEST_DIR}/model.h5 ${CMAKE_SOURCE_DIR})
set_tests_properties(nailforce_view PROPERTIES FIXTURES_REQUIRED nailforced_model TIMEOUT 300
  ENVIRONMENT NF_TEST_ARTIFACTS=${CMAKE_CURRENT_BINARY_DIR}/artifacts)  # screenshots: view.png, view-calibration.png
