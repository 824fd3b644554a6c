# Tests mirror the source tree. nf_add_gtest(NAME SOURCES ... LIBS ...) builds one
# GoogleTest binary and registers each of its tests with CTest. A test that needs
# hardware or a peer it cannot find exits 77 and is counted as skipped.
include(GoogleTest)
function(nf_add_gtest name)
  cmake_parse_arguments(T "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main GTest::gmock nf_warnings)
  target_include_directories(${name} PRIVATE ${NF_INCLUDE_ROOT})
  target_compile_definitions(${name} PRIVATE NF_SOURCE_DIR="${CMAKE_SOURCE_DIR}" NF_BINARY_DIR="${CMAKE_BINARY_DIR}")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES SKIP_RETURN_CODE 77)
endfunction()

foreach(dir common session estimator drivers/force drivers/camera drivers/haptic control tools/phantom daemon clients fuzz)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt AND NOT "${dir}" IN_LIST NF_SKIP_DIRS)
    add_subdirectory(${dir})
  endif()
endforeach()

# Issue 20: the Debian package built, installed into a scratch root, run and removed
# (tests/packaging/test_package.py; docs/daemon.md "Install and package"). As root; 77 otherwise.
add_test(NAME package_install
  COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/packaging/test_package.py ${CMAKE_SOURCE_DIR} ${CMAKE_BINARY_DIR})
set_tests_properties(package_install PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 180 RUN_SERIAL ON)
