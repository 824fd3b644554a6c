# Fuzz targets (docs/reliability.md, "Bad input"), NAME:LIB[+LIB]. Each fuzz_<name>.cpp is built
#  - always, against replay_main.cpp, as CTest test fuzz_replay.<name>: the checked-in
#    corpus (corpus/<name>/) and every crash found so far (regressions/<name>/);
#  - with -DNF_FUZZ=ON and clang, as a libFuzzer binary fuzz_<name> (scripts/fuzz builds
#    the whole tree with -fsanitize=fuzzer-no-link,address,undefined for coverage).
set(NF_FUZZ_TARGETS
  netft:nf_force
  ati_can:nf_force
  robotiq_stream:nf_force
  csv:nf_session
  import_dir:nf_session
  config:nf_runtime+nf_sim_rig
  protocol:nf_protocol
  model_file:nf_estimator
  session_file:nf_session
)
foreach(entry ${NF_FUZZ_TARGETS})
  string(REPLACE ":" ";" parts ${entry})
  list(GET parts 0 name)
  list(GET parts 1 lib)
  string(REPLACE "+" ";" lib "${lib}")  # LIB+LIB: more than one library
  list(GET lib 0 first_lib)
  if(NOT TARGET ${first_lib})
    continue()
  endif()
  set(corpus_name ${name})
  if(name STREQUAL "robotiq_stream")
    set(corpus_name robotiq)
  endif()
  add_executable(fuzz_replay_${name} replay_main.cpp fuzz_${name}.cpp)
  target_link_libraries(fuzz_replay_${name} PRIVATE ${lib} nf_warnings)
  target_include_directories(fuzz_replay_${name} PRIVATE ${NF_INCLUDE_ROOT})
  set(inputs ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${corpus_name})
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/regressions/${corpus_name})
    list(APPEND inputs ${CMAKE_CURRENT_SOURCE_DIR}/regressions/${corpus_name})
  endif()
  add_test(NAME fuzz_replay.${name} COMMAND fuzz_replay_${name} ${inputs})
  if(NF_FUZZ)
    if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
      message(FATAL_ERROR "NF_FUZZ needs clang (libFuzzer): configure with CXX=clang++")
    endif()
    add_executable(fuzz_${name} fuzz_${name}.cpp)
    target_link_libraries(fuzz_${name} PRIVATE ${lib})
    target_include_directories(fuzz_${name} PRIVATE ${NF_INCLUDE_ROOT})
    target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  endif()
endforeach()
