# Control: kinematics, trajectories, the paper's PID, our controller.
add_library(hasel_control src/tracking_metrics.cpp src/trajectory.cpp src/reference_limiter.cpp src/pid.cpp src/controller.cpp src/inverse_model.cpp src/setpoint_follower.cpp)
target_include_directories(hasel_control PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(hasel_control PUBLIC hasel::common Eigen3::Eigen PRIVATE hasel::warnings)
add_library(hasel::control ALIAS hasel_control)
