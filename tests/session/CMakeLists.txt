# The session format (session/): CSV, import directories, HDF5 session files.
nf_add_gtest(test_session
  SOURCES test_csv.cpp test_import_dir.cpp test_session_h5.cpp test_session_hostile.cpp test_output_files.cpp
  LIBS nf_session)
