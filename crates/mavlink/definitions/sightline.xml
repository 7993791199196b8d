<?xml version="1.0"?>
<!--
  sightline's MAVLink dialect: everything in ardupilotmega.xml plus the landmark feed.

  The included XML files beside this one are verbatim copies of the definitions shipped inside
  the mavlink 0.21.0 crate (mavlink/message_definitions/v1.0), so Rust (build.rs with
  mavlink-bindgen 0.21) and Python (pymavlink's mavgen) see the same messages and CRC_EXTRA bytes.

  Message id choice: LANDMARK_OBSERVATION is id 43210.
  Every range allocated in all.xml is avoided: common 300-10000 (and its real messages up to
  12920), uAvionix 10001-10999, ardupilotmega 11000-11999, test/python_array_test 17000-17158,
  icarous 42000-42999, cubepilot/Herelink 50000-50099, ras_a 51000-51999, csAirLink 52000-52099,
  the reserved 52100-52499, marsh 52500-52599, stemstudios 52600-52609, the next block to be
  allocated 52610-52619, the reserved 53000-53999, the future allocation window 54000-60000,
  storm32 60000-60049 and AVSSUAS 60050-60099. 43000-49999 is claimed by no dialect and is not an
  announced allocation window; 43210 also fits in 16 bits, which every MAVLink 2 tool handles.
  Ids above 255 exist only in MAVLink 2: this message cannot be sent as a MAVLink 1 frame.
-->
<mavlink>
  <include>ardupilotmega.xml</include>
  <dialect>43</dialect>
  <enums>
    <enum name="LANDMARK_OBSERVATION_FRAME">
      <description>Frame in which a LANDMARK_OBSERVATION's range/azimuth/elevation and point are expressed.</description>
      <entry value="0" name="LANDMARK_OBSERVATION_FRAME_CAMERA_FRD">
        <description>The camera's own frame, FRD-style as usual in MAVLink: origin at the optical centre, x along the optical axis, y to the right in the image, z down in the image. Azimuth = atan2(y, x), positive to the right. Elevation = atan2(-z, hypot(x, y)), positive up. The camera's mounting on the body is configuration, identified by camera_id.</description>
      </entry>
      <entry value="1" name="LANDMARK_OBSERVATION_FRAME_BODY_FRD">
        <description>The vehicle body frame MAV_FRAME_BODY_FRD: origin at the vehicle's reference point, x forward, y right, z down. Azimuth and elevation are defined as for the camera frame.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="43210" name="LANDMARK_OBSERVATION">
      <description>One detection of a landmark by a camera front end: a bearing and range (and optionally a 3-D point) with covariance, tagged with a tracker identity. Frame convention: see LANDMARK_OBSERVATION_FRAME (x along the optical axis, y right, z down; azimuth positive right, elevation positive up). Unknown values are NaN.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp of the image the detection comes from (UNIX epoch or time since system boot, as for ODOMETRY).</field>
      <field type="uint32_t" name="track_id">Tracker identity of the landmark. The same landmark keeps its id while the front end re-identifies it; a new id is issued whenever it fails to.</field>
      <field type="uint8_t" name="camera_id">Identifier of the camera (its mounting is configuration of the receiver).</field>
      <field type="uint8_t" name="frame" enum="LANDMARK_OBSERVATION_FRAME">Frame of range/azimuth/elevation and x/y/z.</field>
      <field type="float" name="range" units="m" invalid="NaN">Distance from the frame origin to the landmark, NaN if unknown (bearing-only).</field>
      <field type="float" name="azimuth" units="rad">Azimuth atan2(y, x), positive to the right, in [-pi, pi].</field>
      <field type="float" name="elevation" units="rad">Elevation atan2(-z, hypot(x, y)), positive up, in [-pi/2, pi/2].</field>
      <field type="float[6]" name="covariance" invalid="[NaN:]">Upper triangle, row-major, of the 3x3 covariance of (range [m], azimuth [rad], elevation [rad]): entries (0,0) (0,1) (0,2) (1,1) (1,2) (2,2). If unknown, NaN in the first element.</field>
      <field type="float" name="x" units="m" invalid="NaN">Optional 3-D point, x coordinate in the frame, NaN if not given.</field>
      <field type="float" name="y" units="m" invalid="NaN">Optional 3-D point, y coordinate in the frame, NaN if not given.</field>
      <field type="float" name="z" units="m" invalid="NaN">Optional 3-D point, z coordinate in the frame, NaN if not given.</field>
      <field type="uint8_t" name="quality" units="%" invalid="0">Detection confidence: 0 = unknown, 1 = worst, 100 = best.</field>
    </message>
  </messages>
</mavlink>
