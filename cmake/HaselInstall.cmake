# `cmake --install build [--prefix P]` (docs/DEPLOY.md, "Install"):
#   P/bin/                                shoulderd, shoulderctl, qtm-sim, qtm-probe
#   P/share/hasel-shoulder/config/        the shipped profiles: config/*.yaml and config/faults/
#                                         (replaced by every install: do not edit them there)
#   P/etc/hasel-shoulder/shoulderd.yaml   the rig's own config: `extends:` a shipped profile;
#                                         written once, never overwritten (/etc/... for P = /usr)
#   P/lib/systemd/system/shoulderd.service  the unit, its paths those of P
#   P/lib/sysusers.d/hasel-shoulder.conf  the system user shoulderd
#   P/share/doc/hasel-shoulder/           LICENSE, CHANGELOG.md, DEPLOY.md
# The unit and the site config are written when installing, not when configuring, so that
# `--prefix P` (which overrides CMAKE_INSTALL_PREFIX at install time) is the path they name.
# shoulderctl's rule and the python component are in clients/CMakeLists.txt.
include(GNUInstallDirs)
set(HASEL_INSTALL_DATADIR "${CMAKE_INSTALL_DATADIR}/hasel-shoulder")
set(HASEL_INSTALL_DOCDIR "${CMAKE_INSTALL_DATAROOTDIR}/doc/hasel-shoulder")

install(TARGETS shoulderd qtm-sim qtm-probe RUNTIME DESTINATION "${CMAKE_INSTALL_BINDIR}" COMPONENT service)
install(DIRECTORY "${PROJECT_SOURCE_DIR}/config/" DESTINATION "${HASEL_INSTALL_DATADIR}/config" COMPONENT service
  FILES_MATCHING PATTERN "*.yaml" PATTERN "*.fault" PATTERN "systemd" EXCLUDE)
install(FILES "${PROJECT_SOURCE_DIR}/config/systemd/hasel-shoulder.sysusers.conf"
  DESTINATION "lib/sysusers.d" RENAME hasel-shoulder.conf COMPONENT service)
install(FILES "${PROJECT_SOURCE_DIR}/LICENSE" "${PROJECT_SOURCE_DIR}/CHANGELOG.md" "${PROJECT_SOURCE_DIR}/docs/DEPLOY.md"
  DESTINATION "${HASEL_INSTALL_DOCDIR}" COMPONENT service)
install(CODE "
  set(HASEL_SOURCE_DIR \"${PROJECT_SOURCE_DIR}\")
  set(HASEL_BINARY_DIR \"${PROJECT_BINARY_DIR}\")
  set(HASEL_VERSION \"${HASEL_VERSION}\")
  set(HASEL_BINDIR \"${CMAKE_INSTALL_BINDIR}\")
  set(HASEL_SYSCONFDIR \"${CMAKE_INSTALL_SYSCONFDIR}\")
  set(HASEL_DATADIR \"${HASEL_INSTALL_DATADIR}\")
  set(HASEL_DOCDIR \"${HASEL_INSTALL_DOCDIR}\")
  include(\"${PROJECT_SOURCE_DIR}/cmake/HaselInstallUnit.cmake\")" COMPONENT service)
