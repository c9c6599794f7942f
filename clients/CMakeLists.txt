# Clients: shoulderctl (C++, CLI11) and the Python package (clients/python, not built: it uses the
# stubs generated into build/python).
add_subdirectory(cli)

# The Python package with the generated stubs, for `cmake --install build --component python
# --prefix ~/.local` (the user site of Debian's /usr/bin/python3; docs/PYTHON.md).
execute_process(COMMAND /usr/bin/python3 -c "import sys; print(f'lib/python{sys.version_info[0]}.{sys.version_info[1]}/site-packages')"
  OUTPUT_VARIABLE HASEL_PY_SITE OUTPUT_STRIP_TRAILING_WHITESPACE)
set(HASEL_PY_INSTALL_DIR "${HASEL_PY_SITE}" CACHE STRING "where `cmake --install --component python` puts hasel_shoulder, under the prefix")
install(DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/python/hasel_shoulder DESTINATION ${HASEL_PY_INSTALL_DIR}
  COMPONENT python PATTERN "__pycache__" EXCLUDE)
install(DIRECTORY ${CMAKE_BINARY_DIR}/python/hasel DESTINATION ${HASEL_PY_INSTALL_DIR}
  COMPONENT python PATTERN "__pycache__" EXCLUDE)
install(TARGETS shoulderctl DESTINATION bin COMPONENT cli)
add_subdirectory(web)
