nf_add_gtest(test_estimator
  SOURCES test_pairing.cpp test_registration.cpp test_saturation.cpp test_response_curve.cpp test_linear_model.cpp test_model_file.cpp test_dynamics.cpp test_pixel_lag.cpp test_model_selection.cpp test_effective_delay.cpp
  LIBS nf_estimator)
add_subdirectory(direction)
