# The session format (session/): CSV, import directories, HDF5 session files (the batch
# and the streaming writer, the readers, events), the tick log.
nf_add_gtest(test_session
  SOURCES test_csv.cpp test_import_dir.cpp test_session_h5.cpp test_session_hostile.cpp test_output_files.cpp
          test_stream_writer.cpp test_tick_log.cpp
  LIBS nf_session)
