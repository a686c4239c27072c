<?xml version="1.0"?>
<!-- The rescue-ctl MAVLink dialect: the GER network, task offloading and the
     controller's energy queues (DESIGN.md "MAVLink contract", SPEC §2–§7).
     Includes the standard common set; message ids sit in the private range
     52100–52199. Positions are local ENU metres about the scenario origin
     (zone corner), as doubles so that a live view is exact to the slot model.
     Generated with pymavlink's mavgen by mavlink_bridge/dialect.py. -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>52</dialect>
  <enums>
    <enum name="RESCUE_TARGET_KIND">
      <description>Where a task's offloaded part goes (SPEC §3, the decision of S26).</description>
      <entry value="0" name="RESCUE_TARGET_LOCAL"><description>No offload: ς = 1, all on the UAV.</description></entry>
      <entry value="1" name="RESCUE_TARGET_GER"><description>A ground-embedded robot of the UAV's subarea.</description></entry>
      <entry value="2" name="RESCUE_TARGET_AIRSHIP"><description>The airship.</description></entry>
    </enum>
    <enum name="RESCUE_RESULT">
      <description>Outcome of an offload command.</description>
      <entry value="0" name="RESCUE_RESULT_OK"><description>Finished within the deadline τ.</description></entry>
      <entry value="1" name="RESCUE_RESULT_LATE"><description>Finished after the deadline τ.</description></entry>
      <entry value="2" name="RESCUE_RESULT_REJECTED"><description>Not executed: bad slot, subarea, candidate or share.</description></entry>
    </enum>
    <enum name="RESCUE_SLOT_STATE">
      <entry value="0" name="RESCUE_SLOT_WAITING"><description>Waiting for the slot's offload commands.</description></entry>
      <entry value="1" name="RESCUE_SLOT_RUNNING"><description>Tasks of the slot are executing.</description></entry>
      <entry value="2" name="RESCUE_SLOT_EPISODE_DONE"><description>Every slot of the episode has run.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="52100" name="RESCUE_GER_STATUS">
      <description>One GER of the network, streamed by the GER gateway system for every GER in turn.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Simulated time since start.</field>
      <field type="uint16_t" name="slot">Slot whose availability this is (0-based).</field>
      <field type="uint16_t" name="ger_id">GER index j.</field>
      <field type="uint16_t" name="ger_count">Number of GERs J.</field>
      <field type="uint16_t" name="subarea">Subarea (grid cell) b the GER stands in.</field>
      <field type="double" name="x" units="m">East of the zone origin.</field>
      <field type="double" name="y" units="m">North of the zone origin.</field>
      <field type="int32_t" name="lat" units="degE7">Latitude (WGS84).</field>
      <field type="int32_t" name="lon" units="degE7">Longitude (WGS84).</field>
      <field type="double" name="available_hz" units="Hz">f_j(t_i): compute available this slot.</field>
      <field type="double" name="peak_hz" units="Hz">f_j^max.</field>
    </message>
    <message id="52101" name="RESCUE_SUBAREA">
      <description>A subarea's task of this episode (SPEC §2), streamed by the GER gateway.</description>
      <field type="uint16_t" name="subarea">Subarea index b.</field>
      <field type="uint16_t" name="subarea_count">Number of subareas B.</field>
      <field type="double" name="data_bits" units="bits">D_b.</field>
      <field type="double" name="intensity">C_b, cycles per bit.</field>
      <field type="uint8_t" name="visited">1 once a UAV has explored it this episode.</field>
    </message>
    <message id="52102" name="RESCUE_OBSTACLE">
      <description>A risk source (vertical cylinder), streamed by the GER gateway.</description>
      <field type="uint16_t" name="obstacle_id">Index z.</field>
      <field type="uint16_t" name="obstacle_count">Number of risk sources Z.</field>
      <field type="double" name="x" units="m">Centre, east.</field>
      <field type="double" name="y" units="m">Centre, north.</field>
      <field type="double" name="radius" units="m">Radius.</field>
      <field type="double" name="height" units="m">Height above ground.</field>
    </message>
    <message id="52103" name="RESCUE_SLOT_STATUS">
      <description>Where the episode stands, streamed by the GER gateway.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Simulated time since start.</field>
      <field type="uint16_t" name="slot">Current slot i (0-based); equals slot_count when the episode is over.</field>
      <field type="uint16_t" name="slot_count">Slots per episode T.</field>
      <field type="uint8_t" name="state" enum="RESCUE_SLOT_STATE">State of the slot.</field>
      <field type="uint64_t" name="scenario_digest">First 8 bytes of the scenario digest, big-endian.</field>
      <field type="uint32_t" name="seed">Seed of the world's random stream.</field>
    </message>
    <message id="52104" name="RESCUE_UAV_STATE">
      <description>A UAV's slot-level state, streamed by each UAV.</description>
      <field type="uint16_t" name="slot">Slot the UAV is in.</field>
      <field type="double" name="x" units="m">Position, east of the zone origin.</field>
      <field type="double" name="y" units="m">Position, north of the zone origin.</field>
      <field type="double" name="tx_power_w" units="W">P_u of this episode.</field>
      <field type="double" name="bandwidth_hz" units="Hz">B_w of the UAV's U2G link this episode.</field>
      <field type="double" name="energy_used_wh" units="Wh">Mission energy used so far (SPEC §6).</field>
      <field type="double" name="battery_wh" units="Wh">Remaining battery e^rem.</field>
    </message>
    <message id="52110" name="RESCUE_OFFLOAD_COMMAND">
      <description>Controller to UAV: execute this slot's task with the given split. The UAV starts at once, from where it is.</description>
      <field type="uint8_t" name="target_system">UAV system id.</field>
      <field type="uint8_t" name="target_component">Component id.</field>
      <field type="uint32_t" name="task_id">Task id, echoed in the result.</field>
      <field type="uint16_t" name="slot">Slot i of the task.</field>
      <field type="uint16_t" name="subarea">Subarea b assigned to the UAV (S24).</field>
      <field type="uint8_t" name="target_kind" enum="RESCUE_TARGET_KIND">Local, GER or airship.</field>
      <field type="uint8_t" name="candidate">Candidate index k of S26: k &lt; K a GER slot of the subarea, K the airship.</field>
      <field type="int16_t" name="ger_id">GER index j, -1 when not a GER.</field>
      <field type="double" name="local_share">ς, share processed on the UAV, in [0, 1].</field>
    </message>
    <message id="52111" name="RESCUE_OFFLOAD_RESULT">
      <description>UAV to controller: the executed task, with its latency (S10–S15) and energy (S16–S19) parts.</description>
      <field type="uint32_t" name="task_id">Task id of the command.</field>
      <field type="uint16_t" name="slot">Slot i.</field>
      <field type="uint8_t" name="result" enum="RESCUE_RESULT">Outcome.</field>
      <field type="uint8_t" name="served_by" enum="RESCUE_TARGET_KIND">Who computed the offloaded part (the airship on a GER fallback).</field>
      <field type="int16_t" name="ger_id">Serving GER, -1 otherwise.</field>
      <field type="uint8_t" name="fallback">1 if the chosen GER had no compute and the airship served.</field>
      <field type="double" name="local_share">ς executed.</field>
      <field type="double" name="rate_bps" units="bits/s">Mean uplink rate over the transmission.</field>
      <field type="double" name="t_local" units="s">T^loc.</field>
      <field type="double" name="t_tran" units="s">T^tran, integrated over the live geometry.</field>
      <field type="double" name="t_comp" units="s">T^comp at the serving node.</field>
      <field type="double" name="latency" units="s">Task latency T_u.</field>
      <field type="double" name="e_tran" units="J">E^tran.</field>
      <field type="double" name="e_comp" units="J">E^comp.</field>
      <field type="double" name="e_prop" units="J">E^prop of the slot's leg.</field>
      <field type="double" name="e_dete" units="J">E^dete of the slot's leg.</field>
    </message>
    <message id="52120" name="RESCUE_ENERGY_QUEUE">
      <description>Controller to all: a UAV's Lyapunov energy queue after a slot (S20).</description>
      <field type="uint16_t" name="slot">Slot i just finished.</field>
      <field type="uint8_t" name="uav_sysid">UAV system id.</field>
      <field type="double" name="queue_wh" units="Wh">Q_u(t_{i+1}).</field>
      <field type="double" name="energy_wh" units="Wh">Energy of the slot.</field>
      <field type="double" name="budget_wh" units="Wh">Per-slot budget ē.</field>
    </message>
  </messages>
</mavlink>
