# Issue 20: the Python client package (clients/python) against the sim daemon, started by
# tests/daemon/runtime/nftest.py. One CTest entry per test class; the model is the daemon
# tests' fixture (tests/daemon/runtime/make_model.sh).
foreach(t OfflineTest DaemonTest GapTest CalibrateTest)
  add_test(NAME nailforce_client_python_${t}
    COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/test_python_client.py $<TARGET_FILE:nailforced>
            ${CMAKE_BINARY_DIR}/tests/daemon/runtime/fixture/model.h5 ${CMAKE_SOURCE_DIR} ${t})
  set_tests_properties(nailforce_client_python_${t} PROPERTIES TIMEOUT 120 ENVIRONMENT PYTHONDONTWRITEBYTECODE=1)
  if(NOT t STREQUAL "OfflineTest")
    set_tests_properties(nailforce_client_python_${t} PROPERTIES FIXTURES_REQUIRED nailforced_model)
  endif()
endforeach()
# The calibration run's control thread: alone, as tests/daemon's calibration tests.
set_tests_properties(nailforce_client_python_CalibrateTest PROPERTIES RUN_SERIAL ON)
