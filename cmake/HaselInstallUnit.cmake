# Runs at install time (cmake/HaselInstall.cmake's install(CODE)): CMAKE_INSTALL_PREFIX is then the
# prefix being installed to (`--prefix P` included), and DESTDIR is honoured by file(INSTALL).

# A GNUInstallDirs directory made absolute under the install-time prefix; etc follows
# GNUInstallDirs' rule: /etc for the prefixes / and /usr, /etc/opt/... for /opt/...
function(hasel_full_dir out dir)
  if(IS_ABSOLUTE "${dir}")
    set(full "${dir}")
  elseif(dir STREQUAL "etc" AND CMAKE_INSTALL_PREFIX MATCHES "^/(usr/?)?$")
    set(full "/etc")
  elseif(dir STREQUAL "etc" AND CMAKE_INSTALL_PREFIX MATCHES "^/opt/(.+)$")
    set(full "/etc/opt/${CMAKE_MATCH_1}")
  else()
    string(REGEX REPLACE "/$" "" prefix "${CMAKE_INSTALL_PREFIX}")
    set(full "${prefix}/${dir}")
  endif()
  set(${out} "${full}" PARENT_SCOPE)
endfunction()

hasel_full_dir(HASEL_UNIT_BINDIR "${HASEL_BINDIR}")
hasel_full_dir(HASEL_UNIT_DATADIR "${HASEL_DATADIR}")
hasel_full_dir(HASEL_UNIT_DOCDIR "${HASEL_DOCDIR}")
hasel_full_dir(HASEL_UNIT_SYSCONFDIR "${HASEL_SYSCONFDIR}")
hasel_full_dir(HASEL_UNIT_SYSTEMDDIR "lib/systemd/system")
set(HASEL_UNIT_CONFIG "${HASEL_UNIT_SYSCONFDIR}/hasel-shoulder/shoulderd.yaml")

string(MD5 prefix_hash "$ENV{DESTDIR}${CMAKE_INSTALL_PREFIX}")  # two installs at once never share a file
set(staging "${HASEL_BINARY_DIR}/install-staging/${prefix_hash}")
configure_file("${HASEL_SOURCE_DIR}/config/systemd/shoulderd.service.in" "${staging}/shoulderd.service" @ONLY)
file(INSTALL "${staging}/shoulderd.service" DESTINATION "${HASEL_UNIT_SYSTEMDDIR}")

# The rig's own config: written once, an operator's edits are never overwritten.
if(EXISTS "$ENV{DESTDIR}${HASEL_UNIT_CONFIG}")
  message(STATUS "Kept: $ENV{DESTDIR}${HASEL_UNIT_CONFIG} (the rig's own config)")
else()
  configure_file("${HASEL_SOURCE_DIR}/config/systemd/shoulderd.yaml.in" "${staging}/shoulderd.yaml" @ONLY)
  file(INSTALL "${staging}/shoulderd.yaml" DESTINATION "${HASEL_UNIT_SYSCONFDIR}/hasel-shoulder")
endif()
