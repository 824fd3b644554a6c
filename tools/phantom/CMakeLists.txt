# The synthetic phantom finger: test/demo tooling. The estimator must never link it.
add_library(nf_phantom
  phantom.cpp
  family.cpp
  tissue.cpp
  trajectory.cpp
  session.cpp
)
target_include_directories(nf_phantom PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_phantom
  PUBLIC Eigen3::Eigen ${OpenCV_LIBS} nlohmann_json::nlohmann_json nf_output_files
  PRIVATE nf_warnings Threads::Threads)

add_executable(nailforce-phantom main.cpp)
target_link_libraries(nailforce-phantom PRIVATE nf_phantom CLI11::CLI11 nf_warnings)
