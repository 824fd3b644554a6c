# Unit files for nailforced (docs/daemon.md "systemd"). Checked by
# tests/daemon/runtime/verify_unit.sh (systemd-analyze verify) and, as installed by the
# package, by tests/packaging/test_package.sh. The two .socket units are optional: socket
# activation (docs/daemon.md).
#
# The sources name the Debian package's paths (/usr/sbin/nailforced, /usr/share/doc/nailforce).
# They are rewritten for the prefix at install time, not at configure time: CPack installs
# with prefix /usr whatever this tree was configured with, and `cmake --install --prefix P`
# may name another prefix.
include(GNUInstallDirs)
set(NF_UNITS nailforced.service nailforced-data.socket nailforced-control.socket)
set(NF_UNIT_OUT ${CMAKE_CURRENT_BINARY_DIR}/installed)
foreach(u ${NF_UNITS})
  install(CODE "
    file(READ \"${CMAKE_CURRENT_SOURCE_DIR}/${u}\" unit)
    string(REPLACE \"/usr/sbin/nailforced\" \"\${CMAKE_INSTALL_PREFIX}/${CMAKE_INSTALL_SBINDIR}/nailforced\" unit \"\${unit}\")
    string(REPLACE \"file:///usr/share/doc/nailforce/\" \"file://\${CMAKE_INSTALL_PREFIX}/${CMAKE_INSTALL_DOCDIR}/\" unit \"\${unit}\")
    file(WRITE \"${NF_UNIT_OUT}/${u}\" \"\${unit}\")")
  install(FILES ${NF_UNIT_OUT}/${u} DESTINATION lib/systemd/system)
endforeach()
install(FILES nailforce.sysusers.conf DESTINATION lib/sysusers.d RENAME nailforce.conf)
install(FILES nailforce.tmpfiles.conf DESTINATION lib/tmpfiles.d RENAME nailforce.conf)
