# Force/torque sensor drivers: one interface (force_sensor.h), one file pair per backend,
# pure protocol layers (*_protocol / netft_rdt) testable on bytes. docs/drivers-force.md.
pkg_check_modules(MODBUS REQUIRED IMPORTED_TARGET libmodbus)

add_library(nf_force
  force_sensor.cpp
  sensor_base.cpp
  netft_rdt.cpp
  netft_sensor.cpp
  ati_can_protocol.cpp
  ati_can_sensor.cpp
  robotiq_protocol.cpp
  robotiq_sensor.cpp
  sim_sensor.cpp
  replay_sensor.cpp
)
target_include_directories(nf_force PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_force
  PUBLIC nf_common nf_settings Eigen3::Eigen tomlplusplus::tomlplusplus PkgConfig::MODBUS Threads::Threads
  PRIVATE nf_session nf_warnings)  # replay reads recorded sessions (session/, a lower layer)

# Peers for tests, benchmarks and bench work on loopback: a Net F/T RDT simulator.
# Not part of the daemon.
add_library(nf_force_peers netft_simulator.cpp)
target_include_directories(nf_force_peers PUBLIC ${NF_INCLUDE_ROOT})
target_link_libraries(nf_force_peers PUBLIC nf_force Threads::Threads PRIVATE nf_warnings)
