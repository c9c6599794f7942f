// The simulated QTM's parameter replies: GetParameters' XML for General, 3D, 6D and the groups the
// simulated system has nothing in (docs/MOCAP.md, "What qtm-sim serves"). The element and attribute
// names are the ones the Qualisys SDKs' settings readers require; the values describe the
// simulated system: one camera clock at the rig's mocap rate, one rigid body of three markers.
#include <sstream>
#include <string>
#include <vector>

#include "hasel/drivers/sim/qtm_server.h"
#include "qtm_body.h"

namespace hasel::drivers::sim {

namespace {

using qtm_body::kPoints_mm;

std::string label(const std::string& body, int i) { return body + " - " + std::to_string(i + 1); }

std::string xml_escape(const std::string& s) {
  std::string o;
  for (char c : s) {
    switch (c) {
      case '&': o += "&amp;"; break;
      case '<': o += "&lt;"; break;
      case '>': o += "&gt;"; break;
      case '"': o += "&quot;"; break;
      default: o += c;
    }
  }
  return o;
}

void append_6d_xml(std::ostringstream& x, const std::string& body, int minor) {
  const std::string name = xml_escape(body);
  x << "  <The_6D>\n";
  if (minor > 20) {
    // Every element the official C++ SDK requires of a Body (qtm-rt-protocol.md, Session step 5).
    x << "    <Bodies>1</Bodies>\n"
      << "    <Body>\n"
      << "      <Name>" << name << "</Name>\n"
      << "      <Enabled>true</Enabled>\n"
      << "      <Color R=\"255\" G=\"0\" B=\"0\"/>\n"
      << "      <MaximumResidual>10</MaximumResidual>\n"
      << "      <MinimumMarkersInBody>3</MinimumMarkersInBody>\n"
      << "      <BoneLengthTolerance>5</BoneLengthTolerance>\n"
      << "      <Filter Preset=\"No filter\"/>\n"
      << "      <Points>\n";
    for (int i = 0; i < 3; ++i)
      x << "        <Point X=\"" << kPoints_mm[i][0] << "\" Y=\"" << kPoints_mm[i][1] << "\" Z=\"" << kPoints_mm[i][2]
        << "\" Virtual=\"0\" PhysicalId=\"0\" Name=\"" << xml_escape(label(body, i)) << "\"/>\n";
    x << "      </Points>\n"
      << "      <Data_origin X=\"0\" Y=\"0\" Z=\"0\" Relative_body=\"0\">0</Data_origin>\n"
      << "      <Data_orientation R11=\"1\" R12=\"0\" R13=\"0\" R21=\"0\" R22=\"1\" R23=\"0\" R31=\"0\" R32=\"0\" R33=\"1\" "
         "Relative_body=\"0\">0</Data_orientation>\n"
      << "    </Body>\n";
  } else {
    // The layout before 1.21: Bodies, then per body its name, colour and points, then the Euler
    // convention (1.16 on).
    x << "    <Bodies>1</Bodies>\n"
      << "    <Body>\n"
      << "      <Name>" << name << "</Name>\n"
      << "      <RGBColor>255</RGBColor>\n";
    for (int i = 0; i < 3; ++i)
      x << "      <Point><X>" << kPoints_mm[i][0] << "</X><Y>" << kPoints_mm[i][1] << "</Y><Z>" << kPoints_mm[i][2]
        << "</Z></Point>\n";
    x << "    </Body>\n";
    if (minor > 15) x << "    <Euler><First>Roll</First><Second>Pitch</Second><Third>Yaw</Third></Euler>\n";
  }
  x << "  </The_6D>\n";
}

void append_general_xml(std::ostringstream& x, double rate_Hz) {
  // A live system streaming real time: no trigger, no external time base, real-time 3D and 6DOF
  // tracking. qtm-sim models no camera hardware, so it lists no Camera (the 2D components carry
  // none either).
  auto actions = [&](const char* tag, bool rt) {
    x << "    <" << tag << ">\n"
      << "      <PreProcessing2D>false</PreProcessing2D>\n"
      << "      <Tracking>3D</Tracking>\n";
    if (!rt) x << "      <TwinSystemMerge>false</TwinSystemMerge>\n      <SplineFill>false</SplineFill>\n";
    x << "      <AIM>false</AIM>\n"
      << "      <Track6DOF>true</Track6DOF>\n"
      << "      <ForceData>false</ForceData>\n"
      << "      <GazeVector>false</GazeVector>\n";
    if (!rt)
      x << "      <ExportTSV>false</ExportTSV>\n      <ExportC3D>false</ExportC3D>\n"
        << "      <ExportMatlabFile>false</ExportMatlabFile>\n      <ExportAviFile>false</ExportAviFile>\n";
    x << "      <SkeletonSolve>false</SkeletonSolve>\n"
      << "    </" << tag << ">\n";
  };
  x << "  <General>\n"
    << "    <Frequency>" << std::lround(rate_Hz) << "</Frequency>\n"
    << "    <Capture_Time>10.000000</Capture_Time>\n"
    << "    <Start_On_External_Trigger>false</Start_On_External_Trigger>\n"
    << "    <Start_On_Trigger_NO>false</Start_On_Trigger_NO>\n"
    << "    <Start_On_Trigger_NC>false</Start_On_Trigger_NC>\n"
    << "    <Start_On_Trigger_Software>false</Start_On_Trigger_Software>\n"
    << "    <External_Time_Base>\n"
    << "      <Enabled>false</Enabled>\n"
    << "      <Signal_Source>Control port</Signal_Source>\n"
    << "      <Signal_Mode>Periodic</Signal_Mode>\n"
    << "      <Frequency_Multiplier>1</Frequency_Multiplier>\n"
    << "      <Frequency_Divisor>1</Frequency_Divisor>\n"
    << "      <Frequency_Tolerance>1000</Frequency_Tolerance>\n"
    << "      <Nominal_Frequency>None</Nominal_Frequency>\n"
    << "      <Signal_Edge>Negative</Signal_Edge>\n"
    << "      <Signal_Shutter_Delay>0</Signal_Shutter_Delay>\n"
    << "      <Non_Periodic_Timeout>10.000000</Non_Periodic_Timeout>\n"
    << "    </External_Time_Base>\n"
    << "    <External_Timestamp>\n"
    << "      <Enabled>false</Enabled>\n"
    << "      <Type>SMPTE</Type>\n"
    << "      <Frequency>30</Frequency>\n"
    << "    </External_Timestamp>\n";
  actions("Processing_Actions", false);
  actions("RealTime_Processing_Actions", true);
  actions("Reprocessing_Actions", false);
  x << "    <EulerAngles First=\"Roll\" Second=\"Pitch\" Third=\"Yaw\"/>\n"
    << "  </General>\n";
}

void append_3d_xml(std::ostringstream& x, const std::string& body) {
  x << "  <The_3D>\n"
    << "    <AxisUpwards>+Z</AxisUpwards>\n"
    << "    <CalibrationTime>2026-01-01 00:00:00</CalibrationTime>\n"
    << "    <Labels>3</Labels>\n";
  for (int i = 0; i < 3; ++i)
    x << "    <Label>\n"
      << "      <Name>" << xml_escape(label(body, i)) << "</Name>\n"
      << "      <RGBColor>255</RGBColor>\n"
      << "      <Trajectory_Type>Measured</Trajectory_Type>\n"
      << "    </Label>\n";
  x << "    <Bones/>\n"
    << "  </The_3D>\n";
}

}  // namespace

std::string QtmServer::parameters_xml(const std::string& body_name, int minor) {
  std::string xml, error;
  parameters_xml({"6d"}, body_name, minor, 150.0, xml, error);
  return xml;
}

bool QtmServer::parameters_xml(const std::vector<std::string>& what, const std::string& body, int minor, double rate_Hz,
                               std::string& xml, std::string& error) {
  bool general = false, three = false, six = false, analog = false, force = false, image = false, gaze = false,
       eye = false, skeleton = false;
  if (what.empty()) {
    error = "Parse Error";
    return false;
  }
  for (const auto& w : what) {
    if (w == "all") general = three = six = analog = force = image = gaze = eye = skeleton = true;
    else if (w == "general") general = true;
    else if (w == "3d") three = true;
    else if (w == "6d") six = true;
    else if (w == "analog") analog = true;
    else if (w == "force") force = true;
    else if (w == "image") image = true;
    else if (w == "gazevector") gaze = true;
    else if (w == "eyetracker") eye = true;
    else if (w == "skeleton" || w == "skeleton:global") skeleton = true;
    else if (w == "calibration") {
      // qtm-sim has no camera calibration to report (the C++ SDK reads a <calibration> element).
      error = "Parameters not available: qtm-sim has no calibration";
      return false;
    } else {
      error = "Parse Error";
      return false;
    }
  }
  const std::string root = minor > 20 ? "QTM_Parameters_Ver_1." + std::to_string(minor) : std::string("QTM_Parameters");
  std::ostringstream x;
  x << "<" << root << ">\n";
  if (general) append_general_xml(x, rate_Hz);
  if (three) append_3d_xml(x, body);
  if (six) append_6d_xml(x, body, minor);
  // Nothing of these is connected to the simulated system: each element is there, empty, so a
  // client reads "no devices" rather than an error.
  if (analog) x << "  <Analog/>\n";
  if (force) x << "  <Force>\n    <Unit_Length>millimeter</Unit_Length>\n    <Unit_Force>newton</Unit_Force>\n  </Force>\n";
  if (image) x << "  <Image/>\n";
  if (gaze) x << "  <Gaze_Vector/>\n";
  if (eye) x << "  <Eye_Tracker/>\n";
  if (skeleton) x << "  <Skeletons/>\n";
  x << "</" << root << ">\n";
  xml = x.str();
  return true;
}

}  // namespace hasel::drivers::sim
