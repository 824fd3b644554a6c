# The lowest layer (docs/architecture.md): error and force types, the clock, and the thin
# RAII layer over HDF5's C API that the session, model and atlas files share.
add_library(nf_common h5.cpp time.cpp)
target_include_directories(nf_common PUBLIC ${NF_INCLUDE_ROOT} ${HDF5_INCLUDE_DIRS})
target_link_libraries(nf_common PUBLIC Eigen3::Eigen ${HDF5_C_LIBRARIES} PRIVATE nf_warnings)
