<?xml version="1.0"?>
<!--
  smalluav: a generic 4 kg, 2.4 m span electric fixed-wing UAV for the project's SITL.
  Maintained by hand as plain XML. All coefficients are TEXTBOOK-STYLE
  ESTIMATES for a conventional high-aspect-ratio pusher/tractor mini UAV (Tekever AR4 class),
  NOT flight data or a wind-tunnel fit. See docs/jsbsim_sitl.md.
  Conventions: structural frame x aft, y right, z up (metres). +aileron = right roll,
  +elevator = nose down, +rudder = nose left (JSBSim/c172 convention).
  The FCS sums fcs/*-trim-cmd-norm into each surface because FGTrim's full trim drives them.
-->
<fdm_config name="smalluav" version="2.0" release="ALPHA"
            xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
            xsi:noNamespaceSchemaLocation="http://jsbsim.sourceforge.net/JSBSim.xsd">

  <fileheader>
    <author>fixedwing-avoid project</author>
    <description>Generic 4 kg / 2.4 m electric mini UAV, textbook estimates</description>
    <version>1.0</version>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 0.75 </wingarea>
    <wingspan unit="M"> 2.4 </wingspan>
    <chord unit="M"> 0.31 </chord>
    <htailarea unit="M2"> 0.12 </htailarea>
    <htailarm unit="M"> 0.85 </htailarm>
    <vtailarea unit="M2"> 0.06 </vtailarea>
    <vtailarm unit="M"> 0.85 </vtailarm>
    <location name="AERORP" unit="M"><x>0.30</x><y>0</y><z>0</z></location>
    <location name="EYEPOINT" unit="M"><x>0.10</x><y>0</y><z>0.05</z></location>
    <location name="VRP" unit="M"><x>0.30</x><y>0</y><z>0</z></location>
  </metrics>

  <mass_balance>
    <ixx unit="KG*M2"> 0.45 </ixx>
    <iyy unit="KG*M2"> 0.35 </iyy>
    <izz unit="KG*M2"> 0.75 </izz>
    <ixz unit="KG*M2"> 0.0 </ixz>
    <emptywt unit="KG"> 4.0 </emptywt>
    <location name="CG" unit="M"><x>0.30</x><y>0</y><z>0</z></location>
  </mass_balance>

  <ground_reactions>
    <contact type="STRUCTURE" name="NOSE">
      <location unit="M"><x>0.0</x><y>0.0</y><z>-0.08</z></location>
      <static_friction>0.8</static_friction>
      <dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">2000</spring_coeff>
      <damping_coeff unit="N/M/SEC">100</damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="TAIL">
      <location unit="M"><x>1.15</x><y>0.0</y><z>-0.04</z></location>
      <static_friction>0.8</static_friction>
      <dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">2000</spring_coeff>
      <damping_coeff unit="N/M/SEC">100</damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="LEFT_WINGTIP">
      <location unit="M"><x>0.35</x><y>-1.2</y><z>0.02</z></location>
      <static_friction>0.8</static_friction>
      <dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">2000</spring_coeff>
      <damping_coeff unit="N/M/SEC">100</damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="RIGHT_WINGTIP">
      <location unit="M"><x>0.35</x><y>1.2</y><z>0.02</z></location>
      <static_friction>0.8</static_friction>
      <dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">2000</spring_coeff>
      <damping_coeff unit="N/M/SEC">100</damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion>
    <!-- location/orient only on the thruster: JSBSim prints a warning for an engine location -->
    <engine file="bldc_4s_800kv">
      <thruster file="prop_13x8">
        <location unit="M"><x>0.0</x><y>0</y><z>0</z></location>
        <orient unit="DEG"><roll>0</roll><pitch>0</pitch><yaw>0</yaw></orient>
        <sense>1</sense>
        <p_factor>0</p_factor>
      </thruster>
    </engine>
  </propulsion>

  <flight_control name="smalluav">
    <channel name="Pitch">
      <summer name="fcs/pitch-trim-sum">
        <input>fcs/elevator-cmd-norm</input>
        <input>fcs/pitch-trim-cmd-norm</input>
        <clipto><min>-1</min><max>1</max></clipto>
      </summer>
      <actuator name="fcs/pitch-servo">
        <!-- hobby servo: 0.05 s lag, full throw in 0.2 s -->
        <input>fcs/pitch-trim-sum</input>
        <lag>20</lag>
        <rate_limit>10</rate_limit>
        <clipto><min>-1</min><max>1</max></clipto>
        <output>fcs/elevator-pos-norm</output>
      </actuator>
      <aerosurface_scale name="fcs/pitch-surface">
        <input>fcs/elevator-pos-norm</input>
        <range><min>-0.35</min><max>0.35</max></range>
        <output>fcs/elevator-pos-rad</output>
      </aerosurface_scale>
    </channel>
    <channel name="Roll">
      <summer name="fcs/roll-trim-sum">
        <input>fcs/aileron-cmd-norm</input>
        <input>fcs/roll-trim-cmd-norm</input>
        <clipto><min>-1</min><max>1</max></clipto>
      </summer>
      <actuator name="fcs/roll-servo">
        <!-- hobby servo: 0.05 s lag, full throw in 0.2 s -->
        <input>fcs/roll-trim-sum</input>
        <lag>20</lag>
        <rate_limit>10</rate_limit>
        <clipto><min>-1</min><max>1</max></clipto>
        <output>fcs/left-aileron-pos-norm</output>
      </actuator>
      <aerosurface_scale name="fcs/roll-surface">
        <input>fcs/left-aileron-pos-norm</input>
        <range><min>-0.35</min><max>0.35</max></range>
        <output>fcs/left-aileron-pos-rad</output>
      </aerosurface_scale>
    </channel>
    <channel name="Yaw">
      <summer name="fcs/yaw-trim-sum">
        <input>fcs/rudder-cmd-norm</input>
        <input>fcs/yaw-trim-cmd-norm</input>
        <clipto><min>-1</min><max>1</max></clipto>
      </summer>
      <actuator name="fcs/yaw-servo">
        <!-- hobby servo: 0.05 s lag, full throw in 0.2 s -->
        <input>fcs/yaw-trim-sum</input>
        <lag>20</lag>
        <rate_limit>10</rate_limit>
        <clipto><min>-1</min><max>1</max></clipto>
        <output>fcs/rudder-pos-norm</output>
      </actuator>
      <aerosurface_scale name="fcs/yaw-surface">
        <input>fcs/rudder-pos-norm</input>
        <range><min>-0.35</min><max>0.35</max></range>
        <output>fcs/rudder-pos-rad</output>
      </aerosurface_scale>
    </channel>
  </flight_control>

  <aerodynamics>
    <axis name="DRAG">
      <function name="aero/coefficient/CD0">
        <description>Zero-lift drag</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <value>0.035</value>
        </product>
      </function>
      <function name="aero/coefficient/CDi">
        <description>Induced drag, K = 1/(pi e AR) = 0.052</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>aero/cl-squared</property>
          <value>0.052</value>
        </product>
      </function>
      <function name="aero/coefficient/CDstall">
        <description>Extra drag beyond the stall</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <table>
            <independentVar>aero/alpha-rad</independentVar>
            <tableData>
              -1.5700   1.2000
              -0.3000   0.1000
              -0.2200   0.0000
               0.2200   0.0000
               0.3000   0.1000
               0.6000   0.5000
               1.5700   1.2000
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/coefficient/CDbeta">
        <description>Drag due to sideslip</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>aero/mag-beta-rad</property>
          <value>0.15</value>
        </product>
      </function>
      <function name="aero/coefficient/CDde">
        <description>Drag due to elevator</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>fcs/mag-elevator-pos-rad</property>
          <value>0.03</value>
        </product>
      </function>
    </axis>
    <axis name="SIDE">
      <function name="aero/coefficient/CYb">
        <description>Side force due to beta</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>aero/beta-rad</property>
          <value>-0.35</value>
        </product>
      </function>
      <function name="aero/coefficient/CYdr">
        <description>Side force due to rudder (+rudder = nose left)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>fcs/rudder-pos-rad</property>
          <value>0.1</value>
        </product>
      </function>
    </axis>
    <axis name="LIFT">
      <function name="aero/coefficient/CLalpha">
        <description>Lift due to alpha with a stall break (CL0 0.30, CLa 5.0/rad, CLmax 1.45)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <table>
            <independentVar>aero/alpha-rad</independentVar>
            <tableData>
              -1.5700   0.0000
              -0.4000  -0.6000
              -0.2500  -0.9000
              -0.2000  -0.7000
               0.0000   0.3000
               0.2000   1.3000
               0.2440   1.4500
               0.2800   1.3500
               0.3500   1.1000
               0.6000   0.9000
               1.5700   0.0000
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/coefficient/CLde">
        <description>Lift due to elevator (+ = trailing edge down)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>fcs/elevator-pos-rad</property>
          <value>0.3</value>
        </product>
      </function>
      <function name="aero/coefficient/CLq">
        <description>Lift due to pitch rate</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>aero/ci2vel</property>
          <property>velocities/q-aero-rad_sec</property>
          <value>5.0</value>
        </product>
      </function>
      <function name="aero/coefficient/CLadot">
        <description>Lift due to alpha rate</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>aero/ci2vel</property>
          <property>aero/alphadot-rad_sec</property>
          <value>1.5</value>
        </product>
      </function>
    </axis>
    <axis name="ROLL">
      <function name="aero/coefficient/Clb">
        <description>Roll due to beta (dihedral effect)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/beta-rad</property>
          <value>-0.06</value>
        </product>
      </function>
      <function name="aero/coefficient/Clp">
        <description>Roll damping</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property>
          <property>velocities/p-aero-rad_sec</property>
          <value>-0.45</value>
        </product>
      </function>
      <function name="aero/coefficient/Clr">
        <description>Roll due to yaw rate</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property>
          <property>velocities/r-aero-rad_sec</property>
          <value>0.1</value>
        </product>
      </function>
      <function name="aero/coefficient/Clda">
        <description>Roll due to aileron (+ = right roll)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>fcs/left-aileron-pos-rad</property>
          <value>0.15</value>
        </product>
      </function>
      <function name="aero/coefficient/Cldr">
        <description>Roll due to rudder</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>fcs/rudder-pos-rad</property>
          <value>-0.005</value>
        </product>
      </function>
    </axis>
    <axis name="PITCH">
      <function name="aero/coefficient/Cm0">
        <description>Pitching moment at zero alpha (trims near 12 m/s with zero elevator)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <value>0.047</value>
        </product>
      </function>
      <function name="aero/coefficient/Cmalpha">
        <description>Pitch stiffness</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <property>aero/alpha-rad</property>
          <value>-0.8</value>
        </product>
      </function>
      <function name="aero/coefficient/Cmq">
        <description>Pitch damping</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <property>aero/ci2vel</property>
          <property>velocities/q-aero-rad_sec</property>
          <value>-7.0</value>
        </product>
      </function>
      <function name="aero/coefficient/Cmadot">
        <description>Pitch due to alpha rate</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <property>aero/ci2vel</property>
          <property>aero/alphadot-rad_sec</property>
          <value>-3.0</value>
        </product>
      </function>
      <function name="aero/coefficient/Cmde">
        <description>Pitch due to elevator (+ = nose down)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <property>fcs/elevator-pos-rad</property>
          <value>-0.7</value>
        </product>
      </function>
    </axis>
    <axis name="YAW">
      <function name="aero/coefficient/Cnb">
        <description>Weathercock stability</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/beta-rad</property>
          <value>0.1</value>
        </product>
      </function>
      <function name="aero/coefficient/Cnr">
        <description>Yaw damping</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property>
          <property>velocities/r-aero-rad_sec</property>
          <value>-0.12</value>
        </product>
      </function>
      <function name="aero/coefficient/Cnp">
        <description>Yaw due to roll rate</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property>
          <property>velocities/p-aero-rad_sec</property>
          <value>-0.04</value>
        </product>
      </function>
      <function name="aero/coefficient/Cnda">
        <description>Adverse yaw due to aileron</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>fcs/left-aileron-pos-rad</property>
          <value>-0.01</value>
        </product>
      </function>
      <function name="aero/coefficient/Cndr">
        <description>Yaw due to rudder (+rudder = nose left)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>fcs/rudder-pos-rad</property>
          <value>-0.06</value>
        </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
