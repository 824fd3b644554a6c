# The lowest layer (docs/architecture.md): error and force types, the clock, the thin RAII
# layer over HDF5's C API that the session, model and atlas files share, and writing
# outputs safely.

# Outputs written whole or not at all: temporaries removed on errors and signals, output
# directories replaced only when they hold an earlier output of ours (issue 15).
# std::filesystem only, so the phantom tool links it alone.
add_library(nf_output_files output_files.cpp)
target_include_directories(nf_output_files PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_output_files PRIVATE nf_warnings)

add_library(nf_common h5.cpp time.cpp)
target_include_directories(nf_common PUBLIC ${NF_INCLUDE_ROOT} ${HDF5_INCLUDE_DIRS})
target_link_libraries(nf_common PUBLIC Eigen3::Eigen ${HDF5_C_LIBRARIES} nf_output_files PRIVATE nf_warnings)

# The one TOML settings reader (nf_settings).
include(${CMAKE_CURRENT_SOURCE_DIR}/settings.cmake)
