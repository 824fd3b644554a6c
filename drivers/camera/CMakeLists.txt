# Camera role (docs/drivers-camera.md): one interface, one file pair per backend.
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)

add_library(nf_camera STATIC
  camera.cpp
  camera_base.cpp
  frame_pool.cpp
  timestamp_mapper.cpp
  pixel_convert.cpp
  aravis_camera.cpp
  v4l2_logic.cpp
  v4l2_camera.cpp
  sim_camera.cpp
)
target_include_directories(nf_camera PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_camera
  PUBLIC nf_settings ${OpenCV_LIBS} tomlplusplus::tomlplusplus PkgConfig::ARAVIS Threads::Threads
  PRIVATE nf_warnings)

# Replay plays recorded sessions through the session reader (session/, a lower layer).
target_sources(nf_camera PRIVATE replay_camera.cpp)
target_link_libraries(nf_camera PUBLIC nf_session)
