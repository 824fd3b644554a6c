# Haptic device role (docs/haptic.md): the device interface and its backends (the sim
# plant behind the sim device; mlhi), the fault bits and the
# subject's emergency stop. The controller and the supervisor are in control/.
pkg_check_modules(LIBUSB REQUIRED IMPORTED_TARGET libusb-1.0)

add_library(nf_haptic
  faults.cpp
  estop.cpp
  haptic_device.cpp
  mlhi_settings.cpp
  sim_plant.cpp
  sim_device.cpp
)
target_include_directories(nf_haptic PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_haptic
  PUBLIC nf_common nf_settings Eigen3::Eigen tomlplusplus::tomlplusplus Threads::Threads
  PRIVATE PkgConfig::LIBUSB nf_warnings)

# The vendor's Maglev API (ml_api.h and its library), only when given at configure time.
set(NF_MLHI_SDK "" CACHE PATH "Maglev (MLHI) SDK directory holding include/ml_api.h and lib/; empty: no mlhi backend")
if(NF_MLHI_SDK)
  find_path(NF_MLHI_INCLUDE_DIR ml_api.h PATHS ${NF_MLHI_SDK} PATH_SUFFIXES include . NO_DEFAULT_PATH)
  find_library(NF_MLHI_LIBRARY NAMES mlhi_api ml_api mlhi maglev PATHS ${NF_MLHI_SDK} PATH_SUFFIXES lib lib64 .
               NO_DEFAULT_PATH)
  if(NOT NF_MLHI_INCLUDE_DIR OR NOT NF_MLHI_LIBRARY)
    message(FATAL_ERROR "NF_MLHI_SDK=${NF_MLHI_SDK}: expected ml_api.h under include/ and the API library "
                        "(libmlhi_api, libml_api, libmlhi or libmaglev) under lib/; found header "
                        "'${NF_MLHI_INCLUDE_DIR}', library '${NF_MLHI_LIBRARY}' (set NF_MLHI_LIBRARY to name it)")
  endif()
  target_sources(nf_haptic PRIVATE mlhi_device.cpp)
  target_compile_definitions(nf_haptic PUBLIC NF_HAVE_MLHI=1)
  # SYSTEM: the vendor's headers are not held to our warning flags.
  target_include_directories(nf_haptic SYSTEM PUBLIC ${NF_MLHI_INCLUDE_DIR})
  target_link_libraries(nf_haptic PUBLIC ${NF_MLHI_LIBRARY})
  message(STATUS "nf_haptic: mlhi (Maglev) backend built against ${NF_MLHI_SDK}")
else()
  message(STATUS "nf_haptic: the mlhi (Maglev) backend is absent; configure with -DNF_MLHI_SDK=<path to the "
                 "Maglev SDK> to build it (haptic.backend = \"mlhi\" is refused until then)")
endif()
