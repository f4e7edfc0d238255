<?xml version="1.0"?>
<!--
  Brushless DC outrunner on a 4S LiPo (14.8 V), 800 rpm/V, for the project's small UAV.
  Textbook-class figures for a ~400 W 35xx motor, not a measured datasheet.
  brushless_dc_motor (not electric_engine): electric_engine divides by omega = 0 at start and
  diverges at dt = 1/120 with a small prop (see docs/jsbsim_sitl.md).
-->
<brushless_dc_motor name="BLDC 4S 800kv">
  <velocityconstant> 800 </velocityconstant>
  <coilresistance> 0.06 </coilresistance>
  <noloadcurrent> 0.8 </noloadcurrent>
  <maxvolts> 14.8 </maxvolts>
</brushless_dc_motor>
