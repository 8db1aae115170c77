<?xml version="1.0"?>
<!--
  fleet-gcs project dialect: ardupilotmega.xml (which includes common.xml) plus the
  messages no common message covers.

  Message ids 43500-43599 are reserved for this dialect. 43500 was checked against
  every XML bundled with pymavlink 2.4.50 (pymavlink/dialects/v20/*.xml, including
  all.xml, ardupilotmega.xml, development.xml): no message id and no enum value
  (MAV_CMD included) in 43500-43599 is used. See protocols/README.md for the
  generator command.
-->
<mavlink>
  <include>ardupilotmega.xml</include>
  <version>1</version>
  <dialect>43</dialect>
  <messages>
    <message id="43500" name="MINE_DETECTOR_SCAN">
      <description>One scan of a rover's mine detector. A rover that carries a detector sends one of these per scan at a steady rate, also when nothing was found (detected = 0), so that the ground station can credit the area swept by the detector disc. Position of a detected mine is in the rover body frame at the time of the scan.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since system boot) of the scan.</field>
      <field type="float" name="detector_radius_m" units="m">Radius of the disc around the rover that this scan covered.</field>
      <field type="uint8_t" name="detected">0: the scan found nothing inside the disc; 1: a mine was found at (forward_m, right_m).</field>
      <field type="float" name="forward_m" units="m">Mine position along the rover's forward axis (body frame). NaN when detected = 0.</field>
      <field type="float" name="right_m" units="m">Mine position along the rover's right axis (body frame). NaN when detected = 0.</field>
    </message>
  </messages>
</mavlink>
