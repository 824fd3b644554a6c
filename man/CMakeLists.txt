# Man pages, generated at build time (docs/daemon.md "Install and package"):
#   nailforce(1), nailforced(8), nailforce-phantom(1): help2man from the built programs'
#     --help and --version, with the sections in *.h2m; nailforce(1) also gets every
#     subcommand's --help (cli-commands.py);
#   nailforced.toml(5), nailforce-protocol(7): md2man.py from docs/daemon.md "Configuration"
#     and docs/protocol.md.
# Installed gzipped (gzip -n: no name or time stamp) to share/man, as Debian ships them.
include(GNUInstallDirs)
find_program(NF_HELP2MAN help2man REQUIRED)  # scripts/deps.txt
find_program(NF_GZIP gzip REQUIRED)
find_package(Python3 REQUIRED COMPONENTS Interpreter)
set(src ${CMAKE_CURRENT_SOURCE_DIR})
set(out ${CMAKE_CURRENT_BINARY_DIR})
set(v ${PROJECT_VERSION})

# help2man runs each program as ./NAME from its own directory so no build path gets into
# the page. nailforced prints its usage on stderr; nailforce-phantom has no --version.
add_custom_command(OUTPUT ${out}/nailforce.1.gz
  COMMAND Python3::Interpreter ${src}/cli-commands.py $<TARGET_FILE:nailforce> ${out}/nailforce-commands.h2m
  COMMAND ${NF_HELP2MAN} --no-info --section=1 --version-string=${v} --include=${src}/nailforce.h2m
          --include=${out}/nailforce-commands.h2m -o ${out}/nailforce.1 ./nailforce
  COMMAND ${NF_GZIP} -9nf ${out}/nailforce.1
  WORKING_DIRECTORY $<TARGET_FILE_DIR:nailforce>
  DEPENDS nailforce ${src}/nailforce.h2m ${src}/cli-commands.py
  COMMENT "man page nailforce(1)" VERBATIM)
add_custom_command(OUTPUT ${out}/nailforced.8.gz
  COMMAND ${NF_HELP2MAN} --no-info --section=8 --no-discard-stderr --include=${src}/nailforced.h2m
          -o ${out}/nailforced.8 ./nailforced
  COMMAND ${NF_GZIP} -9nf ${out}/nailforced.8
  WORKING_DIRECTORY $<TARGET_FILE_DIR:nailforced>
  DEPENDS nailforced ${src}/nailforced.h2m
  COMMENT "man page nailforced(8)" VERBATIM)
add_custom_command(OUTPUT ${out}/nailforce-phantom.1.gz
  COMMAND ${NF_HELP2MAN} --no-info --section=1 --version-string=${v}
          "--name=synthetic fingernail-coloration sessions for tests and the demo"
          --include=${src}/nailforce-phantom.h2m -o ${out}/nailforce-phantom.1 ./nailforce-phantom
  COMMAND ${NF_GZIP} -9nf ${out}/nailforce-phantom.1
  WORKING_DIRECTORY $<TARGET_FILE_DIR:nailforce-phantom>
  DEPENDS nailforce-phantom ${src}/nailforce-phantom.h2m
  COMMENT "man page nailforce-phantom(1)" VERBATIM)
add_custom_command(OUTPUT ${out}/nailforced.toml.5.gz
  COMMAND Python3::Interpreter ${src}/md2man.py --name nailforced.toml --section 5 --version ${v}
          --summary "nailforced configuration file" --synopsis /etc/nailforce/nailforced.toml
          --doc ${CMAKE_SOURCE_DIR}/docs/daemon.md#Configuration
          --example /etc/nailforce/nailforced.toml=${CMAKE_SOURCE_DIR}/config/nailforced.toml
          --files "/etc/nailforce/nailforced.toml=the configuration nailforced.service starts the daemon with (a conffile)"
          --files "/usr/share/doc/nailforce/examples/sim.toml=the simulated rig, as the tests run it"
          --see-also "nailforced(8), nailforce(1), nailforce-protocol(7); the device backends' keys: /usr/share/doc/nailforce/drivers-camera.md, drivers-force.md, haptic.md"
          -o ${out}/nailforced.toml.5
  COMMAND ${NF_GZIP} -9nf ${out}/nailforced.toml.5
  DEPENDS ${src}/md2man.py ${CMAKE_SOURCE_DIR}/docs/daemon.md ${CMAKE_SOURCE_DIR}/config/nailforced.toml
  COMMENT "man page nailforced.toml(5)" VERBATIM)
add_custom_command(OUTPUT ${out}/nailforce-protocol.7.gz
  COMMAND Python3::Interpreter ${src}/md2man.py --name nailforce-protocol --section 7 --version ${v}
          --summary "the socket protocol of nailforced (version 1)" --doc ${CMAKE_SOURCE_DIR}/docs/protocol.md
          --see-also "nailforced(8), nailforce(1), nailforced.toml(5)" -o ${out}/nailforce-protocol.7
  COMMAND ${NF_GZIP} -9nf ${out}/nailforce-protocol.7
  DEPENDS ${src}/md2man.py ${CMAKE_SOURCE_DIR}/docs/protocol.md
  COMMENT "man page nailforce-protocol(7)" VERBATIM)

add_custom_target(nf_man ALL DEPENDS ${out}/nailforce.1.gz ${out}/nailforced.8.gz ${out}/nailforce-phantom.1.gz
                                     ${out}/nailforced.toml.5.gz ${out}/nailforce-protocol.7.gz)
install(FILES ${out}/nailforce.1.gz ${out}/nailforce-phantom.1.gz DESTINATION ${CMAKE_INSTALL_MANDIR}/man1)
install(FILES ${out}/nailforced.toml.5.gz DESTINATION ${CMAKE_INSTALL_MANDIR}/man5)
install(FILES ${out}/nailforce-protocol.7.gz DESTINATION ${CMAKE_INSTALL_MANDIR}/man7)
install(FILES ${out}/nailforced.8.gz DESTINATION ${CMAKE_INSTALL_MANDIR}/man8)
