# The software version (cmake/HaselVersion.cmake computes HASEL_VERSION from git tags). The
# generated header is compiled into one small library, linked only by the programs that show the
# version: a new commit or tag recompiles one file and relinks those programs, nothing else.
configure_file(${PROJECT_SOURCE_DIR}/cmake/version_generated.h.in
  ${CMAKE_CURRENT_BINARY_DIR}/generated/hasel_version_generated.h @ONLY)
add_library(hasel_version STATIC src/version.cpp)
target_include_directories(hasel_version PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)
target_link_libraries(hasel_version PRIVATE hasel::warnings)
add_library(hasel::version ALIAS hasel_version)
