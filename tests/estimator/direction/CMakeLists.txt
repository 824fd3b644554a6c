# Direction classification (000): tests/estimator/direction mirrors estimator/direction.
nf_add_gtest(test_direction
  SOURCES test_direction_math.cpp test_direction_registration.cpp test_direction_atlas_file.cpp
          test_direction_end_to_end.cpp test_direction_fallbacks.cpp
  LIBS nf_direction nf_phantom)

# The CLI: atlas build, classify (text, JSON, HDF5 and import dirs, labels from forces),
# atlas sweep, bad input.
add_test(NAME cli_direction
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/cli_direction.sh $<TARGET_FILE:nailforce> $<TARGET_FILE:nailforce-phantom>)
set_tests_properties(cli_direction PROPERTIES TIMEOUT 120)
