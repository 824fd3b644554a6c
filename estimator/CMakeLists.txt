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
  PUBLIC Eigen3::Eigen ${OpenCV_LIBS} ${HDF5_C_LIBRARIES} nlohmann_json::nlohmann_json
  PRIVATE nf_warnings)
add_subdirectory(direction)
