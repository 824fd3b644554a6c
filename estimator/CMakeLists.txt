# The estimator: pure functions of their inputs (no threads, no device I/O): every fit and
# predictor, the methods and `auto` (fit.h), model and atlas files.
add_library(nf_estimator
  pairing.cpp
  registration.cpp
  saturation.cpp
  response_curve.cpp
  linear_model.cpp
  dynamics.cpp
  pixel_lag.cpp
  lag_clusters.cpp
  model_selection.cpp
  model_file.cpp
  poly_model.cpp
  fit.cpp
  live_predictor.cpp
  effective_delay.cpp
)
target_include_directories(nf_estimator PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_estimator
  PUBLIC nf_common nf_session Eigen3::Eigen ${OpenCV_LIBS} nlohmann_json::nlohmann_json
  PRIVATE nf_warnings)
add_subdirectory(direction)
