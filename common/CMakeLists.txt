add_library(hasel_common INTERFACE)
target_include_directories(hasel_common INTERFACE $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_common INTERFACE Eigen3::Eigen)
add_library(hasel::common ALIAS hasel_common)
