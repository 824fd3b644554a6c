# Install rules and the Debian package (docs/daemon.md "Install and package").
#   cmake --build build --target deb       the three programs, the man pages, then the .deb
#   cmake --build build --target package   the same after building everything (CPack's own)
# The package installs with prefix /usr (CPack's default for DEB) whatever this tree was
# configured with; the configuration always goes to /etc/nailforce, where nailforced looks
# for it by default (daemon/runtime/main.cpp) and where the unit points.
include(GNUInstallDirs)
install(TARGETS nailforced RUNTIME DESTINATION ${CMAKE_INSTALL_SBINDIR})
install(TARGETS nailforce nailforce-phantom RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(FILES config/nailforced.toml DESTINATION /etc/nailforce)
install(FILES README.md DESTINATION ${CMAKE_INSTALL_DOCDIR})
install(DIRECTORY docs/ DESTINATION ${CMAKE_INSTALL_DOCDIR})
install(FILES config/sim.toml DESTINATION ${CMAKE_INSTALL_DOCDIR}/examples)

set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME nailforce)
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_PACKAGE_CONTACT "nailforce developers <nailforce@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "fingertip force from fingernail coloration: daemon, CLI, phantom")
set(CPACK_PACKAGE_DESCRIPTION "nailforce measures fingertip force with a camera: the colour pattern of the
fingernail and surrounding skin follows the force. This package holds the daemon
nailforced (live predictions on Unix sockets, recording, automated calibration on a
haptic device; systemd units), the command nailforce (import, fit, validate, predict,
report, and the daemon's client) and nailforce-phantom (synthetic sessions). The shipped
configuration runs the built-in simulated rig.")
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)  # nailforce_VERSION_ARCH.deb
set(CPACK_DEBIAN_PACKAGE_SECTION science)
# Library dependencies from the binaries (dpkg-shlibdeps); plus what is used but not linked:
# systemd-sysusers/-tmpfiles in postinst, Chart.js for `nailforce view`.
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_PACKAGE_DEPENDS "systemd, libjs-chart.js")
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA
    ${CMAKE_SOURCE_DIR}/packaging/debian/postinst ${CMAKE_SOURCE_DIR}/packaging/debian/prerm
    ${CMAKE_SOURCE_DIR}/packaging/debian/postrm ${CMAKE_SOURCE_DIR}/packaging/debian/conffiles)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
set(CPACK_STRIP_FILES ON)  # as Debian ships binaries; the build tree keeps the debug info
include(CPack)

add_custom_target(deb
  COMMAND ${CMAKE_CPACK_COMMAND} --config ${CMAKE_BINARY_DIR}/CPackConfig.cmake -B ${CMAKE_BINARY_DIR}
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR} COMMENT "Debian package" VERBATIM)
add_dependencies(deb nailforced nailforce nailforce-phantom nf_man)
