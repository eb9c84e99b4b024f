<?xml version="1.0" encoding="UTF-8"?>
<cdm id="CCSDS_CDM_VERS" version="1.0">
  <header>
    <COMMENT>satavoid example: the planned threat of eval blueprint eval-00010 (risk_eval.encounter_cdm)</COMMENT>
    <CREATION_DATE>2025-11-11T19:53:03.000</CREATION_DATE>
    <ORIGINATOR>SATAVOID</ORIGINATOR>
    <MESSAGE_ID>eval-00010-T0</MESSAGE_ID>
  </header>
  <body>
    <relativeMetadataData>
      <TCA>2025-11-11T19:56:39.274</TCA>
      <MISS_DISTANCE units="m">14.786907095312056</MISS_DISTANCE>
      <RELATIVE_SPEED units="m/s">333.7318111292614</RELATIVE_SPEED>
      <relativeStateVector>
        <RELATIVE_POSITION_R units="m">-11.949927313661926</RELATIVE_POSITION_R>
        <RELATIVE_POSITION_T units="m">8.261891188527867</RELATIVE_POSITION_T>
        <RELATIVE_POSITION_N units="m">2.755542166709179</RELATIVE_POSITION_N>
        <RELATIVE_VELOCITY_R units="m/s">193.6255779629274</RELATIVE_VELOCITY_R>
        <RELATIVE_VELOCITY_T units="m/s">270.2119361252813</RELATIVE_VELOCITY_T>
        <RELATIVE_VELOCITY_N units="m/s">29.5223117923758</RELATIVE_VELOCITY_N>
      </relativeStateVector>
      <COLLISION_PROBABILITY>0.014469530092492633</COLLISION_PROBABILITY>
      <COLLISION_PROBABILITY_METHOD>FOSTER-1992</COLLISION_PROBABILITY_METHOD>
    </relativeMetadataData>
    <segment>
      <metadata>
        <OBJECT>OBJECT1</OBJECT>
        <OBJECT_DESIGNATOR>SATAVOID-AGENT</OBJECT_DESIGNATOR>
        <CATALOG_NAME>NONE</CATALOG_NAME>
        <OBJECT_NAME>AGENT eval-00010</OBJECT_NAME>
        <INTERNATIONAL_DESIGNATOR>UNKNOWN</INTERNATIONAL_DESIGNATOR>
        <EPHEMERIS_NAME>NONE</EPHEMERIS_NAME>
        <COVARIANCE_METHOD>DEFAULT</COVARIANCE_METHOD>
        <MANEUVERABLE>YES</MANEUVERABLE>
        <REF_FRAME>GCRF</REF_FRAME>
      </metadata>
      <data>
        <stateVector>
          <X units="km">11550.121882952091</X>
          <Y units="km">40551.348527270304</Y>
          <Z units="km">0.2758271314137106</Z>
          <X_DOT units="km/s">-2.957051996696333</X_DOT>
          <Y_DOT units="km/s">0.8422465064655658</Y_DOT>
          <Z_DOT units="km/s">0.0012755535276314967</Z_DOT>
        </stateVector>
        <covarianceMatrix>
          <CR_R units="m**2">400.4858002165581</CR_R>
          <CT_R units="m**2">0.007300021229636307</CT_R>
          <CT_T units="m**2">10000.748152489728</CT_T>
          <CN_R units="m**2">1.1892638716619536e-06</CN_R>
          <CN_T units="m**2">-0.0018512886241839692</CN_T>
          <CN_N units="m**2">400.0875885740208</CN_N>
          <CRDOT_R units="m**2/s">0.0022467100211985016</CRDOT_R>
          <CRDOT_T units="m**2/s">-0.7291705827547444</CRDOT_T>
          <CRDOT_N units="m**2/s">1.4625395666057533e-07</CRDOT_N>
          <CRDOT_RDOT units="m**2/s**2">5.718467907364196e-05</CRDOT_RDOT>
          <CTDOT_R units="m**2/s">0.029209379369781713</CTDOT_R>
          <CTDOT_T units="m**2/s">0.003458878522401459</CTDOT_T>
          <CTDOT_N units="m**2/s">5.767218063949695e-09</CTDOT_N>
          <CTDOT_RDOT units="m**2/s**2">2.8982300816633074e-07</CTDOT_RDOT>
          <CTDOT_TDOT units="m**2/s**2">1.8118448553852957e-05</CTDOT_TDOT>
          <CNDOT_R units="m**2/s">-1.9352414519175133e-10</CNDOT_R>
          <CNDOT_T units="m**2/s">1.6063757050223224e-07</CNDOT_T>
          <CNDOT_N units="m**2/s">0.0004049551316101724</CNDOT_N>
          <CNDOT_RDOT units="m**2/s**2">-1.1788366099424761e-11</CNDOT_RDOT>
          <CNDOT_TDOT units="m**2/s**2">-2.3216666098029015e-12</CNDOT_TDOT>
          <CNDOT_NDOT units="m**2/s**2">3.99953418812882e-06</CNDOT_NDOT>
        </covarianceMatrix>
      </data>
    </segment>
    <segment>
      <metadata>
        <OBJECT>OBJECT2</OBJECT>
        <OBJECT_DESIGNATOR>00000</OBJECT_DESIGNATOR>
        <CATALOG_NAME>SATCAT</CATALOG_NAME>
        <OBJECT_NAME>DEBRIS 2</OBJECT_NAME>
        <INTERNATIONAL_DESIGNATOR>UNKNOWN</INTERNATIONAL_DESIGNATOR>
        <EPHEMERIS_NAME>NONE</EPHEMERIS_NAME>
        <COVARIANCE_METHOD>DEFAULT</COVARIANCE_METHOD>
        <MANEUVERABLE>NO</MANEUVERABLE>
        <REF_FRAME>GCRF</REF_FRAME>
      </metadata>
      <data>
        <stateVector>
          <X units="km">11550.110664712165</X>
          <Y units="km">40551.33929730642</Y>
          <Z units="km">0.2785860226977354</Z>
          <X_DOT units="km/s">-3.1638760402231947</X_DOT>
          <Y_DOT units="km/s">1.1024819066056684</Y_DOT>
          <Z_DOT units="km/s">0.030911229540445284</Z_DOT>
        </stateVector>
        <covarianceMatrix>
          <CR_R units="m**2">40050.4943962705</CR_R>
          <CT_R units="m**2">-14.839398346561396</CT_R>
          <CT_T units="m**2">1000121.1289045239</CT_T>
          <CN_R units="m**2">0.00012061045654704268</CN_R>
          <CN_T units="m**2">-0.16892176340190648</CN_T>
          <CN_N units="m**2">40008.73939490426</CN_N>
          <CRDOT_R units="m**2/s">0.2347229985048429</CRDOT_R>
          <CRDOT_T units="m**2/s">-79.48256758067029</CRDOT_T>
          <CRDOT_N units="m**2/s">1.454463532420931e-05</CRDOT_N>
          <CRDOT_RDOT units="m**2/s**2">0.0067189863201737796</CRDOT_RDOT>
          <CTDOT_R units="m**2/s">3.1839341566244377</CTDOT_R>
          <CTDOT_T units="m**2/s">0.5593289222598791</CTDOT_T>
          <CTDOT_N units="m**2/s">4.975285297089306e-07</CTDOT_N>
          <CTDOT_RDOT units="m**2/s**2">1.530345068370362e-05</CTDOT_RDOT>
          <CTDOT_TDOT units="m**2/s**2">0.0018518204565504748</CTDOT_TDOT>
          <CNDOT_R units="m**2/s">-2.108513357283655e-08</CNDOT_R>
          <CNDOT_T units="m**2/s">1.4880181991343351e-05</CNDOT_T>
          <CNDOT_N units="m**2/s">0.04042789358371315</CNDOT_N>
          <CNDOT_RDOT units="m**2/s**2">-1.190143544629782e-09</CNDOT_RDOT>
          <CNDOT_TDOT units="m**2/s**2">-2.0899035385420805e-10</CNDOT_TDOT>
          <CNDOT_NDOT units="m**2/s**2">0.0003999534766022995</CNDOT_NDOT>
        </covarianceMatrix>
      </data>
    </segment>
  </body>
</cdm>
