<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="FTCEKF" guid="371626c5-79ed-9dab-aaa6-075ee0fc61c6" generationTool="PythonFMU 0.7.0" generationDateAndTime="2026-12-25T14:55:17+00:00" variableNamingConvention="structured" description="Fault-tolerant CEKF of Nasri et al. (section 3.2): CEKF1 (magnetometer, gyro, GPS) and CEKF2 (no gyro) on the plant's own model, with a gyro fault detector (chi-square NIS or the paper's likelihood, eqs. 45-48) that switches to CEKF2. Outputs the active filter's estimate at t+h, its standard deviations, the fault flag and mode." author="ftcekf-cosim developers" license="MIT" version="0.1.0">
	<CoSimulation needsExecutionTool="false" canHandleVariableCommunicationStepSize="false" canInterpolateInputs="false" canBeInstantiatedOnlyOncePerProcess="false" canGetAndSetFMUstate="true" canSerializeFMUstate="true" modelIdentifier="FTCEKF" canNotUseMemoryManagementFunctions="true"/>
	<UnitDefinitions>
		<Unit name="1"/>
		<Unit name="1/s">
			<BaseUnit s="-1"/>
		</Unit>
		<Unit name="1/s2">
			<BaseUnit s="-2"/>
		</Unit>
		<Unit name="N">
			<BaseUnit kg="1" m="1" s="-2"/>
		</Unit>
		<Unit name="N.m">
			<BaseUnit kg="1" m="2" s="-2"/>
		</Unit>
		<Unit name="N.s2/rad2">
			<BaseUnit kg="1" m="1" rad="-2"/>
		</Unit>
		<Unit name="kg">
			<BaseUnit kg="1"/>
		</Unit>
		<Unit name="kg.m2">
			<BaseUnit kg="1" m="2"/>
		</Unit>
		<Unit name="kg/rad">
			<BaseUnit kg="1" rad="-1"/>
		</Unit>
		<Unit name="m">
			<BaseUnit m="1"/>
		</Unit>
		<Unit name="m/s">
			<BaseUnit m="1" s="-1"/>
		</Unit>
		<Unit name="m/s2">
			<BaseUnit m="1" s="-2"/>
		</Unit>
		<Unit name="m2">
			<BaseUnit m="2"/>
		</Unit>
		<Unit name="m2/s2">
			<BaseUnit m="2" s="-2"/>
		</Unit>
		<Unit name="m2/s4">
			<BaseUnit m="2" s="-4"/>
		</Unit>
		<Unit name="rad">
			<BaseUnit rad="1"/>
		</Unit>
		<Unit name="rad/s">
			<BaseUnit rad="1" s="-1"/>
		</Unit>
		<Unit name="rad/s2">
			<BaseUnit rad="1" s="-2"/>
		</Unit>
		<Unit name="rad2">
			<BaseUnit rad="2"/>
		</Unit>
		<Unit name="rad2/s2">
			<BaseUnit rad="2" s="-2"/>
		</Unit>
		<Unit name="rad2/s4">
			<BaseUnit rad="2" s="-4"/>
		</Unit>
		<Unit name="s">
			<BaseUnit s="1"/>
		</Unit>
		<Unit name="uT">
			<BaseUnit kg="1" s="-2" A="-1" factor="1e-06"/>
		</Unit>
		<Unit name="uT2">
			<BaseUnit kg="2" s="-4" A="-2" factor="1e-12"/>
		</Unit>
	</UnitDefinitions>
	<LogCategories>
		<Category name="logStatusWarning" description="Log messages with fmi2Warning status."/>
		<Category name="logStatusDiscard" description="Log messages with fmi2Discard status."/>
		<Category name="logStatusError" description="Log messages with fmi2Error status."/>
		<Category name="logStatusFatal" description="Log messages with fmi2Fatal status."/>
		<Category name="logAll" description="Log all messages."/>
	</LogCategories>
	<DefaultExperiment startTime="0.0" stopTime="200.0" stepSize="0.01"/>
	<ModelVariables>
		<ScalarVariable name="mag_x" valueReference="0" description="magnetometer reading, body x" causality="input" variability="continuous">
			<Real start="0.0" unit="uT"/>
		</ScalarVariable>
		<ScalarVariable name="mag_y" valueReference="1" description="magnetometer reading, body y" causality="input" variability="continuous">
			<Real start="0.0" unit="uT"/>
		</ScalarVariable>
		<ScalarVariable name="mag_z" valueReference="2" description="magnetometer reading, body z" causality="input" variability="continuous">
			<Real start="0.0" unit="uT"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_x" valueReference="3" description="gyroscope reading, x (body rate p for gyro_model=body, phi_dot for euler)" causality="input" variability="continuous">
			<Real start="0.0" unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_y" valueReference="4" description="gyroscope reading, y (body rate q, or theta_dot)" causality="input" variability="continuous">
			<Real start="0.0" unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_z" valueReference="5" description="gyroscope reading, z (body rate r, or psi_dot)" causality="input" variability="continuous">
			<Real start="0.0" unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="gps_x" valueReference="6" description="GPS position x, earth frame" causality="input" variability="continuous">
			<Real start="0.0" unit="m"/>
		</ScalarVariable>
		<ScalarVariable name="gps_y" valueReference="7" description="GPS position y, earth frame" causality="input" variability="continuous">
			<Real start="0.0" unit="m"/>
		</ScalarVariable>
		<ScalarVariable name="gps_z" valueReference="8" description="GPS position z (up), earth frame" causality="input" variability="continuous">
			<Real start="0.0" unit="m"/>
		</ScalarVariable>
		<ScalarVariable name="gps_vx" valueReference="9" description="GPS velocity x, earth frame" causality="input" variability="continuous">
			<Real start="0.0" unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="gps_vy" valueReference="10" description="GPS velocity y, earth frame" causality="input" variability="continuous">
			<Real start="0.0" unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="gps_vz" valueReference="11" description="GPS velocity z (up), earth frame" causality="input" variability="continuous">
			<Real start="0.0" unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="gps_new" valueReference="12" description="True when the GPS inputs are a new sample (otherwise the GPS rows are not used this step)" causality="input" variability="discrete">
			<Boolean start="true"/>
		</ScalarVariable>
		<ScalarVariable name="u1" valueReference="13" description="total thrust command held over the step" causality="input" variability="continuous">
			<Real start="4.7628" unit="N"/>
		</ScalarVariable>
		<ScalarVariable name="u2" valueReference="14" description="roll differential thrust command held over the step (torque d*u2)" causality="input" variability="continuous">
			<Real start="0.0" unit="N"/>
		</ScalarVariable>
		<ScalarVariable name="u3" valueReference="15" description="pitch differential thrust command held over the step (torque d*u3)" causality="input" variability="continuous">
			<Real start="0.0" unit="N"/>
		</ScalarVariable>
		<ScalarVariable name="u4" valueReference="16" description="yaw torque command held over the step" causality="input" variability="continuous">
			<Real start="0.0" unit="N.m"/>
		</ScalarVariable>
		<ScalarVariable name="phi_hat" valueReference="17" description="estimated roll angle (ZYX Euler)" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad"/>
		</ScalarVariable>
		<ScalarVariable name="theta_hat" valueReference="18" description="estimated pitch angle (ZYX Euler)" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad"/>
		</ScalarVariable>
		<ScalarVariable name="psi_hat" valueReference="19" description="estimated yaw angle (ZYX Euler)" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad"/>
		</ScalarVariable>
		<ScalarVariable name="phi_dot_hat" valueReference="20" description="estimated roll angle rate" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="theta_dot_hat" valueReference="21" description="estimated pitch angle rate" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="psi_dot_hat" valueReference="22" description="estimated yaw angle rate" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="x_hat" valueReference="23" description="estimated position x, earth frame" causality="output" variability="continuous" initial="calculated">
			<Real unit="m"/>
		</ScalarVariable>
		<ScalarVariable name="y_hat" valueReference="24" description="estimated position y, earth frame" causality="output" variability="continuous" initial="calculated">
			<Real unit="m"/>
		</ScalarVariable>
		<ScalarVariable name="z_hat" valueReference="25" description="estimated position z (up), earth frame" causality="output" variability="continuous" initial="calculated">
			<Real unit="m"/>
		</ScalarVariable>
		<ScalarVariable name="x_dot_hat" valueReference="26" description="estimated velocity x, earth frame" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="y_dot_hat" valueReference="27" description="estimated velocity y, earth frame" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="z_dot_hat" valueReference="28" description="estimated velocity z (up), earth frame" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_phi" valueReference="29" description="standard deviation of the roll angle (ZYX Euler) estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_theta" valueReference="30" description="standard deviation of the pitch angle (ZYX Euler) estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_psi" valueReference="31" description="standard deviation of the yaw angle (ZYX Euler) estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_phi_dot" valueReference="32" description="standard deviation of the roll angle rate estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_theta_dot" valueReference="33" description="standard deviation of the pitch angle rate estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_psi_dot" valueReference="34" description="standard deviation of the yaw angle rate estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_x" valueReference="35" description="standard deviation of the position x, earth frame estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="m" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_y" valueReference="36" description="standard deviation of the position y, earth frame estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="m" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_z" valueReference="37" description="standard deviation of the position z (up), earth frame estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="m" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_x_dot" valueReference="38" description="standard deviation of the velocity x, earth frame estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_y_dot" valueReference="39" description="standard deviation of the velocity y, earth frame estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="sigma_z_dot" valueReference="40" description="standard deviation of the velocity z (up), earth frame estimate, sqrt(P_ii) of the active filter" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="fault_flag" valueReference="41" description="gyro fault declared (latched)" causality="output" variability="discrete" initial="calculated">
			<Boolean/>
		</ScalarVariable>
		<ScalarVariable name="detector_statistic" valueReference="42" description="detector statistic: window mean of the gyro NIS (nis mode, 3 when healthy) or NL of eq. 47 (paper mode); 0 before the first step" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="detector_threshold_upper" valueReference="43" description="fault when the statistic is above this: chi-square upper threshold / N (nis mode) or mu (paper mode)" causality="output" variability="discrete" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="detector_threshold_lower" valueReference="44" description="nis mode: fault when the statistic is below this (variance collapse; 0 when disabled); paper mode: 0 (unused)" causality="output" variability="discrete" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="active_mode" valueReference="45" description="active filter: 1 = CEKF1 (gyro + the admitted sensors), 2 = CEKF2 (no gyro; the admitted magnetometer/GPS); active_sensors says which" causality="output" variability="discrete" initial="calculated">
			<Integer min="1" max="2"/>
		</ScalarVariable>
		<ScalarVariable name="detection_time_s" valueReference="46" description="time the gyro fault was declared; -1 if none (yet). With a latency (latency_*_steps) the validity time of the reading that showed it" causality="output" variability="continuous" initial="calculated">
			<Real unit="s"/>
		</ScalarVariable>
		<ScalarVariable name="detection_known_s" valueReference="47" description="time at which fault_flag went up; -1 if none (yet). Equal to detection_time_s without a latency; with one, later (the delayed horizon sees a reading late; a stuck gyro is caught as its readings arrive)" causality="output" variability="continuous" initial="calculated">
			<Real unit="s"/>
		</ScalarVariable>
		<ScalarVariable name="fault_mag" valueReference="48" description="magnetometer declared faulty and excluded: 1 (latched), back to 0 on re-admission" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="1"/>
		</ScalarVariable>
		<ScalarVariable name="fault_stat_mag" valueReference="49" description="window mean of the magnetometer NIS nu^T S^-1 nu on CEKF2 (CEKF1 in mode cekf1) before the update, 3 when healthy; also while excluded (then against the filter not using it); 0 before the first sample" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="fault_test_mag" valueReference="50" description="test that declared the magnetometer fault: 0 = none, 1 = nis_upper, 2 = nis_lower, 3 = stuck, 4 = nonfinite, 5 = undefined, 6 = likelihood" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="6"/>
		</ScalarVariable>
		<ScalarVariable name="fault_gyro" valueReference="51" description="gyroscope declared faulty and excluded: 1 (latched), back to 0 on re-admission" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="1"/>
		</ScalarVariable>
		<ScalarVariable name="fault_stat_gyro" valueReference="52" description="gyro detector statistic on CEKF1 (window mean of the gyro NIS, 3 when healthy; NL of eq. 47 in paper mode); while the gyro is declared, the window mean of its NIS against CEKF2; 0 before the first sample" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="fault_test_gyro" valueReference="53" description="test that declared the gyroscope fault: 0 = none, 1 = nis_upper, 2 = nis_lower, 3 = stuck, 4 = nonfinite, 5 = undefined, 6 = likelihood" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="6"/>
		</ScalarVariable>
		<ScalarVariable name="fault_gps_pos" valueReference="54" description="GPS position declared faulty and excluded: 1 (latched), back to 0 on re-admission" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="1"/>
		</ScalarVariable>
		<ScalarVariable name="fault_stat_gps_pos" valueReference="55" description="window mean of the GPS position NIS nu^T S^-1 nu on CEKF2 (CEKF1 in mode cekf1) before the update, 3 when healthy; also while excluded (then against the filter not using it); 0 before the first sample" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="fault_test_gps_pos" valueReference="56" description="test that declared the GPS position fault: 0 = none, 1 = nis_upper, 2 = nis_lower, 3 = stuck, 4 = nonfinite, 5 = undefined, 6 = likelihood" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="6"/>
		</ScalarVariable>
		<ScalarVariable name="fault_gps_vel" valueReference="57" description="GPS velocity declared faulty and excluded: 1 (latched), back to 0 on re-admission" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="1"/>
		</ScalarVariable>
		<ScalarVariable name="fault_stat_gps_vel" valueReference="58" description="window mean of the GPS velocity NIS nu^T S^-1 nu on CEKF2 (CEKF1 in mode cekf1) before the update, 3 when healthy; also while excluded (then against the filter not using it); 0 before the first sample" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="fault_test_gps_vel" valueReference="59" description="test that declared the GPS velocity fault: 0 = none, 1 = nis_upper, 2 = nis_lower, 3 = stuck, 4 = nonfinite, 5 = undefined, 6 = likelihood" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="6"/>
		</ScalarVariable>
		<ScalarVariable name="active_sensors" valueReference="60" description="sensors the output filter uses, sum of 1 = mag, 2 = gyro, 4 = gps_pos, 8 = gps_vel" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="15"/>
		</ScalarVariable>
		<ScalarVariable name="handover_reason" valueReference="61" description="why active_mode last changed: 0 = none, 1 = gyro_fault, 2 = filter_nonfinite, 3 = filter_update_failed, 4 = gyro_readmitted" causality="output" variability="discrete" initial="calculated">
			<Integer min="0" max="4"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_bias_x_hat" valueReference="62" description="estimated gyroscope bias b_g, x (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_bias_y_hat" valueReference="63" description="estimated gyroscope bias b_g, y (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_bias_z_hat" valueReference="64" description="estimated gyroscope bias b_g, z (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_scale_x_hat" valueReference="65" description="estimated gyroscope scale-factor error k_g, x (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_scale_y_hat" valueReference="66" description="estimated gyroscope scale-factor error k_g, y (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_scale_z_hat" valueReference="67" description="estimated gyroscope scale-factor error k_g, z (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="mag_bias_x_hat" valueReference="68" description="estimated magnetometer hard-iron offset b_m, x (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="uT"/>
		</ScalarVariable>
		<ScalarVariable name="mag_bias_y_hat" valueReference="69" description="estimated magnetometer hard-iron offset b_m, y (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="uT"/>
		</ScalarVariable>
		<ScalarVariable name="mag_bias_z_hat" valueReference="70" description="estimated magnetometer hard-iron offset b_m, z (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="uT"/>
		</ScalarVariable>
		<ScalarVariable name="dist_phi_ddot_hat" valueReference="71" description="estimated unmodelled angular acceleration d_eta, x (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s2"/>
		</ScalarVariable>
		<ScalarVariable name="dist_theta_ddot_hat" valueReference="72" description="estimated unmodelled angular acceleration d_eta, y (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s2"/>
		</ScalarVariable>
		<ScalarVariable name="dist_psi_ddot_hat" valueReference="73" description="estimated unmodelled angular acceleration d_eta, z (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="rad/s2"/>
		</ScalarVariable>
		<ScalarVariable name="dist_ax_hat" valueReference="74" description="estimated unmodelled acceleration d_xi (earth frame), x (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s2"/>
		</ScalarVariable>
		<ScalarVariable name="dist_ay_hat" valueReference="75" description="estimated unmodelled acceleration d_xi (earth frame), y (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s2"/>
		</ScalarVariable>
		<ScalarVariable name="dist_az_hat" valueReference="76" description="estimated unmodelled acceleration d_xi (earth frame), z (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s2"/>
		</ScalarVariable>
		<ScalarVariable name="drag_hat" valueReference="77" description="estimated horizontal drag per unit mass c_d (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="1/s"/>
		</ScalarVariable>
		<ScalarVariable name="wind_x_hat" valueReference="78" description="estimated horizontal wind (earth frame) w, x (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="wind_y_hat" valueReference="79" description="estimated horizontal wind (earth frame) w, y (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="torque_gain_x_hat" valueReference="80" description="estimated torque-gain error k_tau (true inertia I / (1 + k_tau)), x (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="torque_gain_y_hat" valueReference="81" description="estimated torque-gain error k_tau (true inertia I / (1 + k_tau)), y (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="torque_gain_z_hat" valueReference="82" description="estimated torque-gain error k_tau (true inertia I / (1 + k_tau)), z (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="gust_x_hat" valueReference="83" description="estimated horizontal gust g (earth frame), on top of the wind w, x (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="gust_y_hat" valueReference="84" description="estimated horizontal gust g (earth frame), on top of the wind w, y (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="force_gain_hat" valueReference="85" description="estimated force gain k_F: every translational force per unit mass times 1 + k_F (true mass m / (1 + k_F)) (active filter; 0 when its states are off)" causality="output" variability="continuous" initial="calculated">
			<Real unit="1"/>
		</ScalarVariable>
		<ScalarVariable name="mode" valueReference="86" description="scenario: cekf1 (CEKF1 only, no switching) or ftcekf (switch to CEKF2)" causality="parameter" variability="fixed">
			<String start="ftcekf"/>
		</ScalarVariable>
		<ScalarVariable name="q_preset" valueReference="87" description="process noise: not_optimized or optimized (Table 5), or custom (Q1..Q4)" causality="parameter" variability="fixed">
			<String start="not_optimized"/>
		</ScalarVariable>
		<ScalarVariable name="Q1" valueReference="88" description="process noise variance per step on the angles (used when q_preset = custom)" causality="parameter" variability="fixed">
			<Real start="7.61e-11" unit="rad2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="Q2" valueReference="89" description="process noise variance per step on the angle rates (used when q_preset = custom)" causality="parameter" variability="fixed">
			<Real start="6.72e-07" unit="rad2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="Q3" valueReference="90" description="process noise variance per step on the position (used when q_preset = custom)" causality="parameter" variability="fixed">
			<Real start="2.44e-08" unit="m2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="Q4" valueReference="91" description="process noise variance per step on the velocity (used when q_preset = custom)" causality="parameter" variability="fixed">
			<Real start="2.7e-10" unit="m2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="r_preset" valueReference="92" description="measurement noise: table5 (R of Table 5), matched (from the sensor profile noise_profile), custom (R1..R4), or auto: custom if any of R1..R4 is set, else table5 for noise_profile = paper and matched for the others" causality="parameter" variability="fixed">
			<String start="auto"/>
		</ScalarVariable>
		<ScalarVariable name="noise_profile" valueReference="93" description="sensor profile that r_preset = matched reads: paper, mems, realistic (Sensors.fmu's profiles, docs/sensors.md)" causality="parameter" variability="fixed">
			<String start="paper"/>
		</ScalarVariable>
		<ScalarVariable name="R1" valueReference="94" description="magnetometer measurement noise variance per axis (used when r_preset = custom, or auto with an Ri set; start: Table 5), &gt; 0" causality="parameter" variability="fixed">
			<Real start="0.3" unit="uT2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="R2" valueReference="95" description="gyroscope measurement noise variance per axis (used when r_preset = custom, or auto with an Ri set; start: Table 5), &gt; 0" causality="parameter" variability="fixed">
			<Real start="0.05" unit="rad2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="R3" valueReference="96" description="GPS position measurement noise variance per axis (used when r_preset = custom, or auto with an Ri set; start: Table 5), &gt; 0" causality="parameter" variability="fixed">
			<Real start="0.1" unit="m2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="R4" valueReference="97" description="GPS velocity measurement noise variance per axis (used when r_preset = custom, or auto with an Ri set; start: Table 5), &gt; 0" causality="parameter" variability="fixed">
			<Real start="0.1" unit="m2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0" valueReference="98" description="initial covariance P0 * I(12) (variance in each state's unit squared), &gt; 0" causality="parameter" variability="fixed">
			<Real start="0.1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="bias_learning_start_s" valueReference="99" description="the bias, scale-factor, wind and torque-gain states (gyro_bias_states, mag_bias_states, gyro_scale_states, wind_states, torque_gain_states) take no correction before this time [s]: the attitude converges from X0 first" causality="parameter" variability="fixed">
			<Real start="5.0" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="Q2_cekf2" valueReference="100" description="CEKF2's process noise variance per step on the angle rates from Q2_cekf2_from_s on (0: Q2 throughout, the paper's); CEKF2 has no gyro, and a smaller value keeps its rates, and the heading about the Earth's field, on the model" causality="parameter" variability="fixed">
			<Real start="0.0" unit="rad2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="Q2_cekf2_from_s" valueReference="101" description="CEKF2 flies Q2 until this time [s], while it converges from X0, then Q2_cekf2" causality="parameter" variability="fixed">
			<Real start="3.0" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="torque_gain_lookback_s" valueReference="102" description="CEKF2 takes CEKF1's torque-gain states (torque_gain_states) from this long before the gyro's declaration [s], before the faulty readings reached them" causality="parameter" variability="fixed">
			<Real start="0.5" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="torque_gain_all_terms" valueReference="103" description="the torque-gain states scale every term of eq. (1) divided by an inertia (rotor friction a2 p^2, a5 q^2, a8 r^2 and gyroscopic a3, a6 terms as well as b u), not only the torques b u" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="gust_state_tau_s" valueReference="104" description="correlation time of the gust states (gust_states) [s], &gt; 0" causality="parameter" variability="fixed">
			<Real start="2.0" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="process_rotor_drag_kd" valueReference="105" description="the filters' process model (the plant's airframe code, in still air or in the wind of wind_states): rotor drag: in-plane force per rotor per (rad/s) of rotor speed per (m/s) of air-relative velocity, 0 = off (recommended 1.19e-4, RotorPy Hummingbird)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="kg/rad" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="process_inflow_kz" valueReference="106" description="the filters' process model (the plant's airframe code, in still air or in the wind of wind_states): induced inflow: axial force per rotor per (rad/s) per (m/s) of air velocity through the disc, 0 = off (recommended 2.32e-4, RotorPy Hummingbird)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="kg/rad" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="process_rotor_radius_m" valueReference="107" description="the filters' process model (the plant's airframe code, in still air or in the wind of wind_states): rotor radius for translational lift (momentum theory), 0 = off (recommended 0.10, RotorPy Hummingbird)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="m" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="process_tau_motor_s" valueReference="108" description="the filters' process model (the plant's airframe code, in still air or in the wind of wind_states): first-order motor lag time constant of the four inputs, 0 = off (recommended 0.02, RotorS 1/80 up, 1/40 down)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="process_rotor_k_eta" valueReference="109" description="the filters' process model (the plant's airframe code, in still air or in the wind of wind_states): rotor thrust coefficient T = k_eta w^2 giving the rotor speeds for rotor drag and inflow (RotorPy Hummingbird 5.57e-6)" causality="parameter" variability="fixed">
			<Real start="5.57e-06" unit="N.s2/rad2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_bias_states" valueReference="110" description="augment both filters with gyro bias states b_g (a 15-state filter with the 12 of the paper) (estimator_fmu.states); off in the paper" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="Q_gyro_bias" valueReference="111" description="gyro bias: random-walk variance per filter period, &gt;= 0 (with gyro_bias_states)" causality="parameter" variability="fixed">
			<Real start="1e-10" unit="rad2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_gyro_bias" valueReference="112" description="gyro bias: initial variance (initial estimate 0), &gt; 0 (with gyro_bias_states)" causality="parameter" variability="fixed">
			<Real start="1e-05" unit="rad2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_scale_states" valueReference="113" description="augment both filters with gyroscope scale-factor states k_g, z_gyro = (1 + k_g) W eta_dot + b_g (estimator_fmu.states); off in the paper" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="Q_gyro_scale" valueReference="114" description="gyro scale factor: random-walk variance per filter period, &gt;= 0 (with gyro_scale_states)" causality="parameter" variability="fixed">
			<Real start="1e-10" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_gyro_scale" valueReference="115" description="gyro scale factor: initial variance (initial estimate 0), &gt; 0 (with gyro_scale_states)" causality="parameter" variability="fixed">
			<Real start="0.0009" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="mag_bias_states" valueReference="116" description="augment both filters with magnetometer hard-iron offset states b_m (estimator_fmu.states); off in the paper" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="Q_mag_bias" valueReference="117" description="magnetometer offset: random-walk variance per filter period, &gt;= 0 (with mag_bias_states)" causality="parameter" variability="fixed">
			<Real start="1e-06" unit="uT2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_mag_bias" valueReference="118" description="magnetometer offset: initial variance (initial estimate 0), &gt; 0 (with mag_bias_states)" causality="parameter" variability="fixed">
			<Real start="25.0" unit="uT2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="disturbance_states" valueReference="119" description="augment both filters with disturbance states: unmodelled angular (d_eta) and linear (d_xi) accelerations (estimator_fmu.states); off in the paper" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="Q_dist_torque" valueReference="120" description="angular-acceleration disturbance: random-walk variance per filter period, &gt;= 0 (with disturbance_states)" causality="parameter" variability="fixed">
			<Real start="0.0001" unit="rad2/s4" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_dist_torque" valueReference="121" description="angular-acceleration disturbance: initial variance (initial estimate 0), &gt; 0 (with disturbance_states)" causality="parameter" variability="fixed">
			<Real start="1.0" unit="rad2/s4" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="Q_dist_force" valueReference="122" description="acceleration disturbance: random-walk variance per filter period, &gt;= 0 (with disturbance_states)" causality="parameter" variability="fixed">
			<Real start="0.0001" unit="m2/s4" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_dist_force" valueReference="123" description="acceleration disturbance: initial variance (initial estimate 0), &gt; 0 (with disturbance_states)" causality="parameter" variability="fixed">
			<Real start="1.0" unit="m2/s4" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="drag_state" valueReference="124" description="augment both filters with a horizontal drag state c_d, xi_dot += -c_d (x_dot, y_dot, 0) (rotor drag) (estimator_fmu.states); off in the paper" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="Q_drag" valueReference="125" description="drag: random-walk variance per filter period, &gt;= 0 (with drag_state)" causality="parameter" variability="fixed">
			<Real start="1e-06" unit="1/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_drag" valueReference="126" description="drag: initial variance (initial estimate 0), &gt; 0 (with drag_state)" causality="parameter" variability="fixed">
			<Real start="1.0" unit="1/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="wind_states" valueReference="127" description="augment both filters with horizontal wind states (w_x, w_y), on which the drag acts (needs process_rotor_drag_kd &gt; 0) (estimator_fmu.states); off in the paper" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="Q_wind" valueReference="128" description="wind: random-walk variance per filter period, &gt;= 0 (with wind_states)" causality="parameter" variability="fixed">
			<Real start="0.0001" unit="m2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_wind" valueReference="129" description="wind: initial variance (initial estimate 0), &gt; 0 (with wind_states)" causality="parameter" variability="fixed">
			<Real start="4.0" unit="m2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="torque_gain_states" valueReference="130" description="augment both filters with torque-gain states k_tau, eta_ddot += k_tau (b1 u2, b2 u3, b3 u4) (the inertia's error, learned with the gyro; CEKF2 takes CEKF1's when the gyro is declared failed; torque_gain_all_terms: on every inverse-inertia term of eq. (1)) (estimator_fmu.states); off in the paper" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="Q_torque_gain" valueReference="131" description="torque gain: random-walk variance per filter period, &gt;= 0 (with torque_gain_states)" causality="parameter" variability="fixed">
			<Real start="1e-10" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_torque_gain" valueReference="132" description="torque gain: initial variance (initial estimate 0), &gt; 0 (with torque_gain_states)" causality="parameter" variability="fixed">
			<Real start="0.003" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="gust_states" valueReference="133" description="augment both filters with first-order Gauss-Markov gust states (g_x, g_y), g_{k+1} = exp(-Ts / gust_state_tau_s) g_k + w_k, on top of the wind states (the drag sees w + g; needs wind_states) (estimator_fmu.states); off in the paper" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="Q_gust" valueReference="134" description="gust: Gauss-Markov driving-noise variance per filter period, &gt;= 0 (with gust_states)" causality="parameter" variability="fixed">
			<Real start="0.001" unit="m2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_gust" valueReference="135" description="gust: initial variance (initial estimate 0), &gt; 0 (with gust_states)" causality="parameter" variability="fixed">
			<Real start="0.1" unit="m2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="force_gain_states" valueReference="136" description="augment both filters with a force-gain state k_F: every translational force per unit mass of eqs. (2), (4) (thrust and drag) times 1 + k_F, the mass's error (both filters learn it from the GPS; not with drag_state) (estimator_fmu.states); off in the paper" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="Q_force_gain" valueReference="137" description="force gain: random-walk variance per filter period, &gt;= 0 (with force_gain_states)" causality="parameter" variability="fixed">
			<Real start="1e-10" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="P0_force_gain" valueReference="138" description="force gain: initial variance (initial estimate 0), &gt; 0 (with force_gain_states)" causality="parameter" variability="fixed">
			<Real start="0.003" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="phi0_hat" valueReference="139" description="initial estimate X0 of the roll angle (ZYX Euler) (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="rad" min="-1.5707963267948966" max="1.5707963267948966"/>
		</ScalarVariable>
		<ScalarVariable name="theta0_hat" valueReference="140" description="initial estimate X0 of the pitch angle (ZYX Euler) (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="rad" min="-1.5707963267948966" max="1.5707963267948966"/>
		</ScalarVariable>
		<ScalarVariable name="psi0_hat" valueReference="141" description="initial estimate X0 of the yaw angle (ZYX Euler) (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="-1.0471975511965976" unit="rad"/>
		</ScalarVariable>
		<ScalarVariable name="phi_dot0_hat" valueReference="142" description="initial estimate X0 of the roll angle rate (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="theta_dot0_hat" valueReference="143" description="initial estimate X0 of the pitch angle rate (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="psi_dot0_hat" valueReference="144" description="initial estimate X0 of the yaw angle rate (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="rad/s"/>
		</ScalarVariable>
		<ScalarVariable name="x0_hat" valueReference="145" description="initial estimate X0 of the position x, earth frame (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="m"/>
		</ScalarVariable>
		<ScalarVariable name="y0_hat" valueReference="146" description="initial estimate X0 of the position y, earth frame (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="m"/>
		</ScalarVariable>
		<ScalarVariable name="z0_hat" valueReference="147" description="initial estimate X0 of the position z (up), earth frame (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="m"/>
		</ScalarVariable>
		<ScalarVariable name="x_dot0_hat" valueReference="148" description="initial estimate X0 of the velocity x, earth frame (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="y_dot0_hat" valueReference="149" description="initial estimate X0 of the velocity y, earth frame (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="z_dot0_hat" valueReference="150" description="initial estimate X0 of the velocity z (up), earth frame (paper: psi -pi/3, others 0)" causality="parameter" variability="fixed">
			<Real start="0.0" unit="m/s"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_model" valueReference="151" description="gyro measurement model: body (omega_B = W eta_dot) or euler (eq. 26)" causality="parameter" variability="fixed">
			<String start="body"/>
		</ScalarVariable>
		<ScalarVariable name="detector_mode" valueReference="152" description="gyro fault detector: nis (chi-square NIS + stuck check) or paper (eqs. 45-48)" causality="parameter" variability="fixed">
			<String start="nis"/>
		</ScalarVariable>
		<ScalarVariable name="pfa_upper" valueReference="153" description="NIS upper-tail false-alarm probability per test, in (0, 0.5)" causality="parameter" variability="fixed">
			<Real start="1e-08" unit="1" min="0.0" max="0.5"/>
		</ScalarVariable>
		<ScalarVariable name="pfa_lower" valueReference="154" description="NIS lower-tail (variance collapse) false-alarm probability, [0, 0.5), 0 = off" causality="parameter" variability="fixed">
			<Real start="1e-08" unit="1" min="0.0" max="0.5"/>
		</ScalarVariable>
		<ScalarVariable name="window" valueReference="155" description="NIS sliding window length [samples], 1..100000" causality="parameter" variability="fixed">
			<Integer start="50" min="1" max="100000"/>
		</ScalarVariable>
		<ScalarVariable name="persistence" valueReference="156" description="consecutive failing tests to declare the fault, &gt;= 1" causality="parameter" variability="fixed">
			<Integer start="3" min="1"/>
		</ScalarVariable>
		<ScalarVariable name="arming_delay_s" valueReference="157" description="no detector test before this time after the start, &gt;= 0" causality="parameter" variability="fixed">
			<Real start="5.0" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="stuck_count" valueReference="158" description="bit-identical consecutive gyro readings that fail the test; 0 = off, else &gt;= 2" causality="parameter" variability="fixed">
			<Integer start="3" min="0"/>
		</ScalarVariable>
		<ScalarVariable name="lsb_gyro_rad_s" valueReference="159" description="gyro quantization step for the quantization-aware stuck check; 0 = not quantized (lsb), -1 = the noise_profile's figure (paper: not quantized)" causality="parameter" variability="fixed">
			<Real start="-1.0" unit="rad/s" min="-1.0"/>
		</ScalarVariable>
		<ScalarVariable name="noise_std_gyro_rad_s" valueReference="160" description="gyro white noise std per sample for the quantization-aware stuck check; 0 = not quantized (lsb), -1 = the noise_profile's figure (paper: not quantized)" causality="parameter" variability="fixed">
			<Real start="-1.0" unit="rad/s" min="-1.0"/>
		</ScalarVariable>
		<ScalarVariable name="lsb_mag_uT" valueReference="161" description="magnetometer quantization step for the quantization-aware stuck check; 0 = not quantized (lsb), -1 = the noise_profile's figure (paper: not quantized)" causality="parameter" variability="fixed">
			<Real start="-1.0" unit="uT" min="-1.0"/>
		</ScalarVariable>
		<ScalarVariable name="noise_std_mag_uT" valueReference="162" description="magnetometer white noise std per sample for the quantization-aware stuck check; 0 = not quantized (lsb), -1 = the noise_profile's figure (paper: not quantized)" causality="parameter" variability="fixed">
			<Real start="-1.0" unit="uT" min="-1.0"/>
		</ScalarVariable>
		<ScalarVariable name="saturation_gyro_rad_s" valueReference="163" description="the gyro's range: a reading at or beyond it is clipped, not a rate (the filters do not fuse that axis; the stuck check knows the clip value); 0 = none, -1 = the noise_profile's figure (paper: none)" causality="parameter" variability="fixed">
			<Real start="-1.0" unit="rad/s" min="-1.0"/>
		</ScalarVariable>
		<ScalarVariable name="stuck_pfa" valueReference="164" description="per-sample false-alarm probability of the stuck check of a quantized sensor, in (0, 0.5): it sets the run of identical codes that fails the test" causality="parameter" variability="fixed">
			<Real start="1e-09" unit="1" min="0.0" max="0.5"/>
		</ScalarVariable>
		<ScalarVariable name="nis_calibration_s" valueReference="165" description="NIS tests calibrated over this long after arming_delay_s (their thresholds fitted to the measured NIS mean, spread and correlation); 0 = off (plain chi-square); -1 = auto: 0 for noise_profile = paper, 20 s for the other profiles" causality="parameter" variability="fixed">
			<Real start="-1.0" unit="s" min="-1.0"/>
		</ScalarVariable>
		<ScalarVariable name="nis_gross_factor" valueReference="166" description="a magnetometer or GPS reading whose NIS exceeds this many times its test's one-sample threshold, or that is not finite, is declared at once, without the persistence (a gross error the filters would otherwise fuse for persistence readings); 0 = off, else &gt; 1" causality="parameter" variability="fixed">
			<Real start="0.0" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="nis_calibration_spread" valueReference="167" description="with a NIS calibration: also fit the thresholds to the measured spread of the window sums (bursts the lag-1 correlation misses); false = the lag-1 model alone" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="rho" valueReference="168" description="penalty rho of eq. 46 (paper mode), &gt; 0" causality="parameter" variability="fixed">
			<Real start="0.011" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="mu" valueReference="169" description="threshold mu of eq. 48 (paper mode), &gt; 0" causality="parameter" variability="fixed">
			<Real start="3.08125" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="paper_w_source" valueReference="170" description="w in eq. 46 (paper mode): measurement (gyro reading) or predicted (h_gyro(X_bar))" causality="parameter" variability="fixed">
			<String start="measurement"/>
		</ScalarVariable>
		<ScalarVariable name="fault_tolerance" valueReference="171" description="every-sensor monitoring, exclusion and recovery: auto (on in detector_mode nis, off in paper: the paper's gyro-only scheme), on, off" causality="parameter" variability="fixed">
			<String start="auto"/>
		</ScalarVariable>
		<ScalarVariable name="monitor_mag" valueReference="172" description="monitor the magnetometer (declare, exclude, re-admit)" causality="parameter" variability="fixed">
			<Boolean start="true"/>
		</ScalarVariable>
		<ScalarVariable name="monitor_gyro" valueReference="173" description="monitor the gyroscope (declare, exclude, re-admit) with the gyro detector above" causality="parameter" variability="fixed">
			<Boolean start="true"/>
		</ScalarVariable>
		<ScalarVariable name="monitor_gps_pos" valueReference="174" description="monitor the GPS position (declare, exclude, re-admit)" causality="parameter" variability="fixed">
			<Boolean start="true"/>
		</ScalarVariable>
		<ScalarVariable name="monitor_gps_vel" valueReference="175" description="monitor the GPS velocity (declare, exclude, re-admit)" causality="parameter" variability="fixed">
			<Boolean start="true"/>
		</ScalarVariable>
		<ScalarVariable name="readmit_gyro_s" valueReference="176" description="a declared gyro is re-admitted after passing its test against CEKF2 this long [s]; 0 = latched (the paper)" causality="parameter" variability="fixed">
			<Real start="2.0" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="window_mag" valueReference="177" description="magnetometer test: NIS sliding window [samples of the sensor], 1..100000" causality="parameter" variability="fixed">
			<Integer start="50" min="1" max="100000"/>
		</ScalarVariable>
		<ScalarVariable name="pfa_upper_mag" valueReference="178" description="magnetometer test: NIS upper-tail false-alarm probability per test, in (0, 0.5)" causality="parameter" variability="fixed">
			<Real start="1e-08" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="pfa_lower_mag" valueReference="179" description="magnetometer test: NIS lower-tail (variance collapse) false-alarm probability, [0, 0.5), 0 = off" causality="parameter" variability="fixed">
			<Real start="0.0" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="stuck_count_mag" valueReference="180" description="magnetometer test: bit-identical consecutive readings on an axis that fail the test; 0 = off, else &gt;= 2" causality="parameter" variability="fixed">
			<Integer start="3" min="0"/>
		</ScalarVariable>
		<ScalarVariable name="persistence_mag" valueReference="181" description="magnetometer test: consecutive failing tests to declare the fault, &gt;= 1" causality="parameter" variability="fixed">
			<Integer start="3" min="0"/>
		</ScalarVariable>
		<ScalarVariable name="readmit_mag_s" valueReference="182" description="magnetometer test: re-admission after passing the test this long without a failure [s]; 0 = never" causality="parameter" variability="fixed">
			<Real start="2.0" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="window_gps_pos" valueReference="183" description="GPS position test: NIS sliding window [samples of the sensor], 1..100000" causality="parameter" variability="fixed">
			<Integer start="50" min="1" max="100000"/>
		</ScalarVariable>
		<ScalarVariable name="pfa_upper_gps_pos" valueReference="184" description="GPS position test: NIS upper-tail false-alarm probability per test, in (0, 0.5)" causality="parameter" variability="fixed">
			<Real start="1e-08" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="pfa_lower_gps_pos" valueReference="185" description="GPS position test: NIS lower-tail (variance collapse) false-alarm probability, [0, 0.5), 0 = off" causality="parameter" variability="fixed">
			<Real start="0.0" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="stuck_count_gps_pos" valueReference="186" description="GPS position test: bit-identical consecutive readings on an axis that fail the test; 0 = off, else &gt;= 2" causality="parameter" variability="fixed">
			<Integer start="3" min="0"/>
		</ScalarVariable>
		<ScalarVariable name="persistence_gps_pos" valueReference="187" description="GPS position test: consecutive failing tests to declare the fault, &gt;= 1" causality="parameter" variability="fixed">
			<Integer start="3" min="0"/>
		</ScalarVariable>
		<ScalarVariable name="readmit_gps_pos_s" valueReference="188" description="GPS position test: re-admission after passing the test this long without a failure [s]; 0 = never" causality="parameter" variability="fixed">
			<Real start="2.0" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="window_gps_vel" valueReference="189" description="GPS velocity test: NIS sliding window [samples of the sensor], 1..100000" causality="parameter" variability="fixed">
			<Integer start="50" min="1" max="100000"/>
		</ScalarVariable>
		<ScalarVariable name="pfa_upper_gps_vel" valueReference="190" description="GPS velocity test: NIS upper-tail false-alarm probability per test, in (0, 0.5)" causality="parameter" variability="fixed">
			<Real start="1e-08" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="pfa_lower_gps_vel" valueReference="191" description="GPS velocity test: NIS lower-tail (variance collapse) false-alarm probability, [0, 0.5), 0 = off" causality="parameter" variability="fixed">
			<Real start="0.0" unit="1" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="stuck_count_gps_vel" valueReference="192" description="GPS velocity test: bit-identical consecutive readings on an axis that fail the test; 0 = off, else &gt;= 2" causality="parameter" variability="fixed">
			<Integer start="3" min="0"/>
		</ScalarVariable>
		<ScalarVariable name="persistence_gps_vel" valueReference="193" description="GPS velocity test: consecutive failing tests to declare the fault, &gt;= 1" causality="parameter" variability="fixed">
			<Integer start="3" min="0"/>
		</ScalarVariable>
		<ScalarVariable name="readmit_gps_vel_s" valueReference="194" description="GPS velocity test: re-admission after passing the test this long without a failure [s]; 0 = never" causality="parameter" variability="fixed">
			<Real start="2.0" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="latency_imu_steps" valueReference="195" description="latency of the magnetometer and gyroscope readings [filter periods]: a reading arriving at t was valid at t - latency x step_size_s and is fused at that time, the filter running on a horizon delayed by the larger latency and its estimate propagated to t on the model (estimator_fmu.delay); 0 and 0 = undelayed fusion. A host that steps every FMU at once (Jacobi) delivers readings one period late: 1" causality="parameter" variability="fixed">
			<Integer start="0" min="0" max="1000"/>
		</ScalarVariable>
		<ScalarVariable name="latency_gps_steps" valueReference="196" description="latency of the GPS readings [filter periods]: a reading arriving at t was valid at t - latency x step_size_s and is fused at that time, the filter running on a horizon delayed by the larger latency and its estimate propagated to t on the model (estimator_fmu.delay); 0 and 0 = undelayed fusion. A host that steps every FMU at once (Jacobi) delivers readings one period late: 1" causality="parameter" variability="fixed">
			<Integer start="0" min="0" max="1000"/>
		</ScalarVariable>
		<ScalarVariable name="output_correction" valueReference="197" description="with latency_gps_steps &gt; latency_imu_steps: the magnetometer and gyro readings ahead of the delayed horizon also correct the output as it is propagated to t (the active filter's last gain without GPS, fixed), while the gyro is used (not after its declaration); false = the output is the horizon estimate propagated on the model" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="keep_last_attitude" valueReference="198" description="once the gyro is declared, a windowed test does not exclude a magnetometer that still reads an Earth-strength field (the last attitude sensor); a dead one is excluded as before" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="handover_state" valueReference="199" description="when the gyro is declared failed, CEKF2 restarts from CEKF1's stored state from before the faulty readings (torque_gain_lookback_s old) and replays the magnetometer and GPS readings since then; off: the paper's switch to the warm CEKF2" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="track_torque_gain" valueReference="200" description="before any declaration of the gyro, CEKF2 takes CEKF1's torque gains (torque_gain_states) from a snapshot torque_gain_lookback_s old at every snapshot, flown as known; off: CEKF2 flies the nominal inertia until the hand-over" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="gyro_onset_lookback" valueReference="201" description="the look-back snapshot of handover_state and track_torque_gain is also no newer than the last step at which the gyro's window mean of NIS was at its healthy mean (a soft gyro fault declared seconds after its onset); none that old in the history: CEKF2 keeps its own state; off: torque_gain_lookback_s alone" causality="parameter" variability="fixed">
			<Boolean start="false"/>
		</ScalarVariable>
		<ScalarVariable name="history_s" valueReference="202" description="readings and filter states kept for rollback and replay on an exclusion [s], in (0, 60]" causality="parameter" variability="fixed">
			<Real start="2.0" unit="s" min="0.0" max="60.0"/>
		</ScalarVariable>
		<ScalarVariable name="dr_q3" valueReference="203" description="dead reckoning: position process noise variance per step added to Q3 while GPS position is excluded" causality="parameter" variability="fixed">
			<Real start="0.0001" unit="m2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="dr_q4" valueReference="204" description="dead reckoning: velocity process noise variance per step added to Q4 while GPS position and velocity are excluded" causality="parameter" variability="fixed">
			<Real start="0.001" unit="m2/s2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="step_size_s" valueReference="205" description="filter period Ts; the communication step must be an integer multiple of it" causality="parameter" variability="fixed">
			<Real start="0.01" unit="s" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="m" valueReference="206" description="mass in the filter's process model (Table 4; change for mismatch studies)" causality="parameter" variability="fixed">
			<Real start="0.486" unit="kg" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="Ix" valueReference="207" description="inertia about body x in the filter's model" causality="parameter" variability="fixed">
			<Real start="0.0038278" unit="kg.m2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="Iy" valueReference="208" description="inertia about body y in the filter's model" causality="parameter" variability="fixed">
			<Real start="0.0038278" unit="kg.m2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="Iz" valueReference="209" description="inertia about body z in the filter's model" causality="parameter" variability="fixed">
			<Real start="0.0076566" unit="kg.m2" min="0.0"/>
		</ScalarVariable>
		<ScalarVariable name="drag" valueReference="210" description="factor on all Table 4 friction/drag coefficients (Kfa*, Kfd*) in the filter's model; 1 = Table 4" causality="parameter" variability="fixed">
			<Real start="1.0" unit="1" min="0.0"/>
		</ScalarVariable>
	</ModelVariables>
	<ModelStructure>
		<Outputs>
			<Unknown index="18" dependencies=""/>
			<Unknown index="19" dependencies=""/>
			<Unknown index="20" dependencies=""/>
			<Unknown index="21" dependencies=""/>
			<Unknown index="22" dependencies=""/>
			<Unknown index="23" dependencies=""/>
			<Unknown index="24" dependencies=""/>
			<Unknown index="25" dependencies=""/>
			<Unknown index="26" dependencies=""/>
			<Unknown index="27" dependencies=""/>
			<Unknown index="28" dependencies=""/>
			<Unknown index="29" dependencies=""/>
			<Unknown index="30" dependencies=""/>
			<Unknown index="31" dependencies=""/>
			<Unknown index="32" dependencies=""/>
			<Unknown index="33" dependencies=""/>
			<Unknown index="34" dependencies=""/>
			<Unknown index="35" dependencies=""/>
			<Unknown index="36" dependencies=""/>
			<Unknown index="37" dependencies=""/>
			<Unknown index="38" dependencies=""/>
			<Unknown index="39" dependencies=""/>
			<Unknown index="40" dependencies=""/>
			<Unknown index="41" dependencies=""/>
			<Unknown index="42" dependencies=""/>
			<Unknown index="43" dependencies=""/>
			<Unknown index="44" dependencies=""/>
			<Unknown index="45" dependencies=""/>
			<Unknown index="46" dependencies=""/>
			<Unknown index="47" dependencies=""/>
			<Unknown index="48" dependencies=""/>
			<Unknown index="49" dependencies=""/>
			<Unknown index="50" dependencies=""/>
			<Unknown index="51" dependencies=""/>
			<Unknown index="52" dependencies=""/>
			<Unknown index="53" dependencies=""/>
			<Unknown index="54" dependencies=""/>
			<Unknown index="55" dependencies=""/>
			<Unknown index="56" dependencies=""/>
			<Unknown index="57" dependencies=""/>
			<Unknown index="58" dependencies=""/>
			<Unknown index="59" dependencies=""/>
			<Unknown index="60" dependencies=""/>
			<Unknown index="61" dependencies=""/>
			<Unknown index="62" dependencies=""/>
			<Unknown index="63" dependencies=""/>
			<Unknown index="64" dependencies=""/>
			<Unknown index="65" dependencies=""/>
			<Unknown index="66" dependencies=""/>
			<Unknown index="67" dependencies=""/>
			<Unknown index="68" dependencies=""/>
			<Unknown index="69" dependencies=""/>
			<Unknown index="70" dependencies=""/>
			<Unknown index="71" dependencies=""/>
			<Unknown index="72" dependencies=""/>
			<Unknown index="73" dependencies=""/>
			<Unknown index="74" dependencies=""/>
			<Unknown index="75" dependencies=""/>
			<Unknown index="76" dependencies=""/>
			<Unknown index="77" dependencies=""/>
			<Unknown index="78" dependencies=""/>
			<Unknown index="79" dependencies=""/>
			<Unknown index="80" dependencies=""/>
			<Unknown index="81" dependencies=""/>
			<Unknown index="82" dependencies=""/>
			<Unknown index="83" dependencies=""/>
			<Unknown index="84" dependencies=""/>
			<Unknown index="85" dependencies=""/>
			<Unknown index="86" dependencies=""/>
		</Outputs>
		<InitialUnknowns>
			<Unknown index="18"/>
			<Unknown index="19"/>
			<Unknown index="20"/>
			<Unknown index="21"/>
			<Unknown index="22"/>
			<Unknown index="23"/>
			<Unknown index="24"/>
			<Unknown index="25"/>
			<Unknown index="26"/>
			<Unknown index="27"/>
			<Unknown index="28"/>
			<Unknown index="29"/>
			<Unknown index="30"/>
			<Unknown index="31"/>
			<Unknown index="32"/>
			<Unknown index="33"/>
			<Unknown index="34"/>
			<Unknown index="35"/>
			<Unknown index="36"/>
			<Unknown index="37"/>
			<Unknown index="38"/>
			<Unknown index="39"/>
			<Unknown index="40"/>
			<Unknown index="41"/>
			<Unknown index="42"/>
			<Unknown index="43"/>
			<Unknown index="44"/>
			<Unknown index="45"/>
			<Unknown index="46"/>
			<Unknown index="47"/>
			<Unknown index="48"/>
			<Unknown index="49"/>
			<Unknown index="50"/>
			<Unknown index="51"/>
			<Unknown index="52"/>
			<Unknown index="53"/>
			<Unknown index="54"/>
			<Unknown index="55"/>
			<Unknown index="56"/>
			<Unknown index="57"/>
			<Unknown index="58"/>
			<Unknown index="59"/>
			<Unknown index="60"/>
			<Unknown index="61"/>
			<Unknown index="62"/>
			<Unknown index="63"/>
			<Unknown index="64"/>
			<Unknown index="65"/>
			<Unknown index="66"/>
			<Unknown index="67"/>
			<Unknown index="68"/>
			<Unknown index="69"/>
			<Unknown index="70"/>
			<Unknown index="71"/>
			<Unknown index="72"/>
			<Unknown index="73"/>
			<Unknown index="74"/>
			<Unknown index="75"/>
			<Unknown index="76"/>
			<Unknown index="77"/>
			<Unknown index="78"/>
			<Unknown index="79"/>
			<Unknown index="80"/>
			<Unknown index="81"/>
			<Unknown index="82"/>
			<Unknown index="83"/>
			<Unknown index="84"/>
			<Unknown index="85"/>
			<Unknown index="86"/>
		</InitialUnknowns>
	</ModelStructure>
</fmiModelDescription>
