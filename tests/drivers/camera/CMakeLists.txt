# Camera driver tests (docs/drivers-camera.md, "Tests").
nf_add_gtest(test_camera_core
  SOURCES test_camera_core.cpp test_timestamp_mapper.cpp test_pixel_convert.cpp test_v4l2_logic.cpp
  LIBS nf_camera)

# Real GigE Vision peers on 127.0.0.1:3956. One GVCP port: these tests never run in parallel.
add_executable(test_camera_aravis test_camera_aravis.cpp)
target_link_libraries(test_camera_aravis PRIVATE nf_camera GTest::gtest GTest::gtest_main nf_warnings)
target_include_directories(test_camera_aravis PRIVATE ${NF_INCLUDE_ROOT})
gtest_discover_tests(test_camera_aravis DISCOVERY_TIMEOUT 60
  PROPERTIES SKIP_RETURN_CODE 77 RESOURCE_LOCK gvcp_loopback_3956 TIMEOUT 180 LABELS "peer"
             RUN_SERIAL TRUE)  # a loaded CPU makes the fake camera process itself drop packets

if(TARGET nf_session)
  nf_add_gtest(test_camera_replay SOURCES test_camera_replay.cpp LIBS nf_camera nf_force nf_session)
endif()
