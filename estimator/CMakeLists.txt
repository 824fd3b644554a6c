# Writing outputs safely: temporaries removed on errors and signals, output directories
# replaced only when they hold an earlier output of ours (issue 15). std::filesystem only,
# so the phantom tool links it too.
add_library(nf_output_files output_files.cpp)
target_include_directories(nf_output_files PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_output_files PRIVATE nf_warnings)

# The estimator: pure functions of their inputs (no threads, no device I/O).
add_library(nf_estimator
  pairing.cpp
  registration.cpp
  saturation.cpp
  response_curve.cpp
  linear_model.cpp
  dynamics.cpp
  model_selection.cpp
  h5.cpp
  model_file.cpp
  poly_model.cpp
)
target_include_directories(nf_estimator PUBLIC ${NF_INCLUDE_ROOT} ${HDF5_INCLUDE_DIRS})
target_link_libraries(nf_estimator
  PUBLIC Eigen3::Eigen ${OpenCV_LIBS} ${HDF5_C_LIBRARIES} nlohmann_json::nlohmann_json nf_output_files
  PRIVATE nf_warnings)
add_subdirectory(direction)
