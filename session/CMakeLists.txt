# The session format, alone (docs/session-format.md): import directories, HDF5 session
# files (the schema in format.h; the batch and the recorder's streaming writer, the reader,
# events), frames on demand, and a calibration run's tick log. Below the estimator and the
# drivers: replay backends read it.
add_library(nf_session
  session.cpp
  csv.cpp
  image_io.cpp
  import_dir.cpp
  session_h5.cpp
  session_file.cpp
  stream_writer.cpp
  events.cpp
  tick_log.cpp
)
target_include_directories(nf_session PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_session PUBLIC nf_common ${OpenCV_LIBS} nlohmann_json::nlohmann_json PRIVATE nf_warnings)
