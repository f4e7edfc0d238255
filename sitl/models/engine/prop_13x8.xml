<?xml version="1.0"?>
<!--
  A hand-made 13x8 two-blade propeller for the project's small UAV.
  C_THRUST = 0.105 - 0.04 J - 0.12 J^2 and C_POWER = 0.045 + 0.01 J - 0.06 J^2: smooth fits of the
  shape of published APC thin-electric data, NOT a measured table.
  ixx is about 5x a real 13" prop: FGPropulsion::GetSteadyState (used by the trim) marches the
  engine in 0.5 s steps and does not converge with a realistic 3e-4 kg*m2 (docs/jsbsim_sitl.md).
-->
<propeller name="prop_13x8">
  <ixx unit="KG*M2"> 1.5e-3 </ixx>
  <diameter unit="IN"> 13 </diameter>
  <numblades> 2 </numblades>
  <constspeed> 0 </constspeed>

  <table name="C_THRUST" type="internal">
    <tableData>
      0.00   0.1050
      0.05   0.1027
      0.10   0.0998
      0.15   0.0963
      0.20   0.0922
      0.25   0.0875
      0.30   0.0822
      0.35   0.0763
      0.40   0.0698
      0.45   0.0627
      0.50   0.0550
      0.55   0.0467
      0.60   0.0378
      0.65   0.0283
      0.70   0.0182
      0.75   0.0075
      0.80  -0.0038
      0.85  -0.0157
      0.90  -0.0282
      0.95  -0.0413
      1.00  -0.0550
      1.05  -0.0693
      1.10  -0.0842
    </tableData>
  </table>

  <table name="C_POWER" type="internal">
    <tableData>
      0.00   0.0450
      0.05   0.0454
      0.10   0.0454
      0.15   0.0452
      0.20   0.0446
      0.25   0.0437
      0.30   0.0426
      0.35   0.0411
      0.40   0.0394
      0.45   0.0374
      0.50   0.0350
      0.55   0.0323
      0.60   0.0294
      0.65   0.0261
      0.70   0.0226
      0.75   0.0187
      0.80   0.0146
      0.85   0.0101
      0.90   0.0054
      0.95   0.0003
      1.00  -0.0050
      1.05  -0.0106
      1.10  -0.0166
    </tableData>
  </table>
</propeller>
