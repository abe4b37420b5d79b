# The README's "Measured" table: each row names its record under docs/results/, the values it
# reads (dotted paths) and how they are printed. Rebuild: python -m duav.bench.headline
# (tests/unit/test_headline.py fails when README.md differs from these records).
- what: Foxglove live view, one viewer (3 rounds, interleaved with no view and an idle view)
  record: foxglove-20261216T034419Z.json
  values: {cpu: rows.2.view_cpu_pct, lo: rows.2.view_cpu_pct_range.0, hi: rows.2.view_cpu_pct_range.1,
           miss: rows.2.krc_missed, m_lo: rows.2.krc_missed_range.0, m_hi: rows.2.krc_missed_range.1,
           miss0: rows.0.krc_missed, m0_lo: rows.0.krc_missed_range.0, m0_hi: rows.0.krc_missed_range.1,
           load: machine.loadavg.0}
  figure: "{cpu:.2f} % of a core [{lo:.2f}–{hi:.2f}] (goal ≤ 5 %); FRI misses per window {miss:.0f} [{m_lo:.0f}–{m_hi:.0f}] vs {miss0:.0f} [{m0_lo:.0f}–{m0_hi:.0f}] with no view; load {load:.0f}"
  command: python -m duav.bench foxglove
- what: repeating mission on the real graph (30-minute soak)
  record: soak-20261216T224103Z.json
  values: {caught: total.caught, n: total.attempts, pct: total.catch_%, cyc: total.cycle_s.p50,
           lost: published_vs_recorded.camera/image.lost_at_least,
           pub: published_vs_recorded.camera/image.published_last_health,
           arm: published_vs_recorded.arm/state.lost_at_least, armn: published_vs_recorded.arm/state.recorded,
           raw: recorder_frames.degraded.duav/camera/image, shed: recorder_frames.shed, bk: recorder_frames.backlog_mb_max,
           rec: memory_after_warmup.recorder.slope_mb_per_min, vis: memory_after_warmup.vision.slope_mb_per_min,
           v0: memory_after_warmup.vision.first_mb, v1: memory_after_warmup.vision.last_mb,
           r0: memory_after_warmup.recorder.first_mb, r1: memory_after_warmup.recorder.last_mb,
           f0: rows.0.fri_miss_per_min, fl0: rows.0.floor_miss_per_min, f1: rows.1.fri_miss_per_min, fl1: rows.1.floor_miss_per_min,
           l0: rows.1.loadavg_1m, l1: rows.2.loadavg_1m}
  figure: "{caught}/{n} attempts caught against truth ({pct:.0f} %, goal ≥ 95 %), no false grab, cycle p50 {cyc:.1f} s; FRI misses below the floor measured in the same window in 6 of 6 windows (e.g. {f0:.0f} vs {fl0:.0f} and {f1:.0f} vs {fl1:.0f} a minute); nothing lost: {lost} of {pub} camera frames and {arm} of {armn} arm/state missing (published vs recorded), {shed} frames shed, {raw} frames stored raw at the start (input backlog high-water {bk:.0f} MB); memory: the recorder {rec:+.2f} MB/min ({r0:.0f} → {r1:.0f} MB), vision {vis:+.2f} MB/min by its slope ({v0:.0f} → {v1:.0f} MB), the others ≤ 0.02; the recorder at nice -10; quiet machine, load {l0:.0f}–{l1:.0f} (the graph's own)"
  command: python -m duav.bench soak --minutes 30 --out docs/results
- what: the same mission for 60 minutes on a quiet machine (the estimate on the keyframe, the recorder's raw allowance regained at 10 MB/min, vision trimming its heap every 30 s)
  record: soak-20261217T065826Z.json
  values: {caught: total.caught, n: total.attempts, shed: recorder_frames.shed, pub: published_vs_recorded.camera/image.published_last_health,
           arm: published_vs_recorded.arm/state.recorded,
           v0: windows.0._memory.vision.anon_mean_mb, v11: windows.11._memory.vision.anon_mean_mb, vs: trends.memory.vision.slope_per_min, vp: trends.memory.vision.p_up,
           fs: trends.memory.fusion.slope_per_min, rec: recording_bytes, p0: windows.0.pss_total_mb, p1: windows.11.pss_total_mb,
           l0: windows.5.loadavg_1m, l1: windows.9.loadavg_1m, f2: windows.2.fri_miss_per_min, fl2: windows.2.floor_miss_per_min,
           f0: windows.0.fri_miss_per_min, fl0: windows.0.floor_miss_per_min, f7: windows.7.fri_miss_per_min, fl7: windows.7.floor_miss_per_min}
  figure: "{caught}/{n} caught against truth; FRI at or below the floor in 10 of 12 windows (e.g. {f7:.1f} vs {fl7:.0f} a minute), above it in 10–15 min ({f2:.1f} vs {fl2:.0f}) and where the floor missed none ({f0:.1f} vs {fl0:.0f}); lost: {shed} of {pub} camera frames shed (goal nothing lost — not met; the recorder behind under the graph's own load), 0 of {arm} arm states; own memory: vision {v0:.1f} → {v11:.1f} MB, {vs:.3f} MB/min (p = {vp:.2f}: flat; it grew in steps before), fusion {fs:.3f} MB/min; the only node growing by the test, the recorder, is its input queue filling to its bound; the recording {rec:,} bytes, 99 % of its 3 GB budget (raw frames outside the rate: fixed since); the whole graph {p0:.0f}–{p1:.0f} MB proportional (goal < 1 GB — met); load {l0:.1f}–{l1:.1f}, the graph's own"
  command: python -m duav.bench soak --minutes 60 --out docs/results
- what: the default mission's recording, the recorder at SCHED_RR 10 (graph.yaml) vs the normal scheduler, 6 interleaved rounds on a saturated machine (its price in the repeating mission, fewer catch attempts succeeding, in docs/reliability.md)
  record: docking-20261217T085326Z.json
  values: {rt: rows.12.frames_lost_%, cfs: rows.13.frames_lost_%, rts: rows.12.small_lost, cs: rows.13.small_lost,
           rtp: rows.12.image_to_setpoint_ms_p50, cp: rows.13.image_to_setpoint_ms_p50,
           ok: rows.12.success_%, ok2: rows.13.success_%, load: machine.loadavg.0}
  figure: "camera frames lost {rt:.2f} % vs {cfs:.0f} %, small messages lost {rts} vs {cs}, caught {ok:.0f} % vs {ok2:.0f} %; the price: image → setpoint p50 {rtp:.0f} vs {cp:.0f} ms (higher in 5 of 6 rounds) and more KRC misses; load {load:.0f} (the graph's own, on a machine far slower than the day before)"
  command: python -m duav.bench docking --skip-catch --cond-runs 0 --graph-runs 6 --variant "cfs:recorder.realtime.policy=other"
- what: the same mission for 30 minutes on the final code (the autogroup niceness, two malloc arenas, the FRI loop's compute-ahead)
  record: soak-20261217T043411Z.json
  values: {caught: total.caught, n: total.attempts, shed: recorder_frames.shed,
           f0: windows.1.fri_miss_per_min, fl0: windows.1.floor_miss_per_min, f4: windows.4.fri_miss_per_min, fl4: windows.4.floor_miss_per_min,
           v2: windows.2._memory.vision.anon_mean_mb, v5: windows.5._memory.vision.anon_mean_mb,
           p0: windows.1.pss_total_mb, p1: windows.5.pss_total_mb}
  figure: "{caught}/{n} caught against truth; FRI at or below the floor in every window (e.g. {f0:.1f} vs {fl0:.0f} and {f4:.1f} vs {fl4:.0f} a minute); lost: {shed} camera frames shed (goal nothing lost — not met; 4323 in the hour before the fix); own memory: no node growing by the test, but vision {v2:.1f} MB (10–15 min) → {v5:.1f} MB (25–30 min), in steps (goal not shown); the whole graph {p0:.0f}–{p1:.0f} MB proportional, router included (goal < 1 GB — met)"
  command: python -m duav.bench soak --minutes 30 --out docs/results
- what: the same mission for 60 minutes beside two niced jobs, on a machine with autogroup scheduling (each node's own memory judged; one-sided Mann–Kendall test and Theil–Sen slope over its windows)
  record: soak-20261217T034846Z.json
  values: {caught: total.caught, n: total.attempts, pct: total.catch_%, cyc: total.cycle_s.p50,
           shed: recorder_frames.shed, pub: published_vs_recorded.camera/image.published_last_health,
           rs: trends.fri.ratio_to_floor.s, rp: trends.fri.ratio_to_floor.p_up,
           vs: trends.memory.vision.slope_per_min, vp: trends.memory.vision.p_up,
           v0: windows.1._memory.vision.anon_mean_mb, v1: windows.11._memory.vision.anon_mean_mb,
           fs: trends.memory.fusion.slope_per_min, f0: windows.1._memory.fusion.anon_mean_mb,
           f1: windows.11._memory.fusion.anon_mean_mb, l0: windows.1.loadavg_1m, l1: windows.9.loadavg_1m}
  figure: "{caught}/{n} attempts caught against truth ({pct:.1f} %), cycle p50 {cyc:.1f} s; FRI misses against the floor of each window: no trend (S = {rs}, p = {rp:.2f}); **lost: {shed} of {pub} camera frames shed** (goal nothing lost: not met — the recorder's nice -10 did not count against other sessions under autogroup; fixed since, see docs/reliability.md); own memory: **vision growing**, {vs:.2f} MB/min (p = {vp:.3f}; {v0:.0f} → {v1:.0f} MB, slowing; goal not met), fusion {fs:.3f} MB/min ({f0:.1f} → {f1:.1f} MB: flat over the hour), the others ≤ 0.02 except the recorder (0.09, p = 0.08); load {l0:.0f}–{l1:.0f}"
  command: python -m duav.bench soak --minutes 60 --out docs/results
- what: catch a gusting hover (1 cm RMS), in-process on a simulated clock, judged against truth (the 2.5σ grab margin)
  record: docking-20261217T132326Z.json
  values: {ours: rows.0.success_%, thesis: rows.1.success_%, n: rows.0.runs, err: rows.0.grab_err_mm_p50,
           emax: rows.0.grab_err_mm_max, s0: catch.seeds.0}
  figure: "{ours:.0f} % of {n} seeded missions (grab error p50 {err:.1f} mm, max {emax:.1f} mm) vs {thesis:.0f} % for the thesis's saved-pose rule; seeds {s0}+ (disjoint from development)"
  command: python -m duav.bench docking --runs 10 --cond-runs 10 --cond-baseline-runs 5 --graph-runs 0 --jobs 2
- what: the issue-11 conditions (moving drone 8 cm RMS, gusts 4 cm, Y move in Prey with yaw, camera 50/400 ms ±30 ms, 2 s occlusion in the thesis Y move), in-process, the 2.5σ grab margin (on a loaded machine the real graph aborts more grabs, see docs/reliability.md)
  record: docking-20261217T132326Z.json
  values: {a: rows.2.success_%, b: rows.4.success_%, c: rows.6.success_%, d: rows.8.success_%, e: rows.10.success_%,
           f: rows.12.success_%, g: rows.14.success_%, fb: rows.13.success_%, rb: rows.5.success_%,
           re: rows.14.reacq_3s_%, n: rows.2.runs, s0: conditions.seeds.first,
           da: rows.2.disagree, db: rows.4.disagree, dc: rows.6.disagree, dd: rows.8.disagree,
           de: rows.10.disagree, df: rows.12.disagree, dg: rows.14.disagree}
  figure: "ours {a:.0f}/{b:.0f}/{c:.0f}/{d:.0f}/{e:.0f}/{f:.0f}/{g:.0f} % caught ({n} seeds each from {s0}); strategy verdicts that disagree with truth {da}/{db}/{dc}/{dd}/{de}/{df}/{dg}; issue-11 features off: {rb:.0f} % moving, {fb:.0f} % at 400 ms; re-acquired within 3 s after the occlusion: {re:.0f} % (goal ≥ 95 %)"
  command: python -m duav.bench docking --runs 10 --cond-runs 10 --cond-baseline-runs 5 --graph-runs 0 --jobs 2
- what: recording of the default graph end to end (every frame JPEG, rate-controlled to 45 MB/min)
  record: recording-20261216T130549Z.json
  values: {mission: graph.0.MB, m_n: graph.0.frames, m_pub: graph.0.frames_published, mpm: graph.1.MB_per_min,
           gbh: graph.1.GB_per_hour_at_second_half_rate, k_n: graph.1.frames, k_pub: graph.1.frames_published,
           gbh30: graph.1.GB_per_hour_at_30fps, load: graph.1.loadavg_1min_mean}
  figure: "default mission {mission:.1f} MB, {m_n} of {m_pub} camera frames kept (goal ≤ 150 MB); 10-minute repeating run {mpm:.1f} MB/min, {gbh:.1f} GB an hour in its second half, {gbh30:.1f} GB an hour with every frame (goal ≤ 3), {k_n} of {k_pub} camera frames kept; load {load:.0f}"
  command: python -m duav.bench recording --graph-runs 1 --keep-running-s 600
- what: transport, process to process on loopback (Node + codec vs raw zenoh-python)
  record: transport-20261216T192148Z.json
  values: {ours: rows.1.p50_us, raw: rows.0.p50_us, x: rows.1.x_raw_p50, xq: rows.3.x_raw_p50, xi: rows.4.x_raw_p50,
           xc: rows.2.x_raw_p50, img: rows.10.p50_ms, imgraw: rows.9.p50_ms, drops: rows.10.drops, load: machine.loadavg.0}
  figure: "Estimate round trip p50 {ours:.0f} µs vs {raw:.0f} µs raw = {x:.2f}× (goal ≤ 1.5× — met at the pooled p50, per round 1.07–2.07× (docs/benchmarks.md): inputs dispatched on the Zenoh thread while their callbacks are quick; every message handed to the event loop, the old default, {xq:.1f}× in the same run; the codec in raw callbacks alone {xc:.2f}×); 720p at 30 Hz then {img:.2f} ms p50 vs {imgraw:.2f} ms raw, {drops} drops (goal < 3 ms — not met then; the next row); load {load:.1f}"
  command: python -m duav.bench transport --stages --codec --rounds 5 --pings 5000 --out docs/results
- what: 720p frames at 30 Hz, process to process on loopback, frames published from the node's shared-memory pool (2026-12-17), 30 s per configuration
  record: transport-20261217T015750Z.json
  values: {node: rows.1.p50_ms, raw: rows.0.p50_ms, x: rows.1.x_raw_p50, p99: rows.1.p99_ms, drops: rows.1.drops, n: rows.1.n,
           noff: rows.3.p50_ms, roff: rows.2.p50_ms, load: machine.loadavg.0}
  figure: "Node {node:.2f} ms p50 ({p99:.1f} ms p99) vs {raw:.2f} ms raw = {x:.2f}×, {drops} drops of {n} (goal < 3 ms, no drops — met in this run; one 30 s window per configuration, not interleaved rounds); with shared memory off {noff:.2f} vs {roff:.2f} ms; load {load:.1f}"
  command: python -m duav.bench transport --skip a --image-seconds 30 --out docs/results
- what: fusion cost per IMU sample and per keyframe, replay of a seeded 40 s stream, 5 interleaved rounds [min–max over rounds]
  record: fusion-20261217T015832Z.json
  values: {oi: rows.0.on_imu_us_p50, xb: rows.0.on_imu_p50_x_before, xe: rows.0.on_imu_p50_x_ekf, kf: rows.0.kf_ms_p99, load: machine.loadavg.0}
  figure: "on_imu p50 {oi} µs (goal < 10 µs — met on a quiet machine), {xb}× the plain per-sample path (duav/fusion/reference.py), {xe}× the thesis EKF; keyframe p99 {kf} ms; load {load:.1f}"
  command: python -m duav.bench fusion --sections cost --rounds 5 --cost-seconds 40 --out docs/results
- what: the same with the default graph running beside it
  record: fusion-20261217T020125Z.json
  values: {oi: rows.0.on_imu_us_p50, kf: rows.0.kf_ms_p99, kfc: rows.0.kf_cpu_ms_p99, kfb: rows.1.kf_ms_p99, load: machine.loadavg.0}
  figure: "on_imu p50 {oi} µs (goal < 10 µs — borderline: the interval reaches 10.1); keyframe p99 {kf} ms wall, {kfc} ms CPU (goal < 5 ms with the graph running — not met; the plain path {kfb} ms in the same rounds); load {load:.1f}"
  command: python -m duav.bench fusion --sections cost --rounds 5 --cost-seconds 40 --graph --out docs/results
- what: pipeline latency on the real graph, image arrival → the setpoint that uses it (each image once), 5 missions as shipped (fusion publishes the estimate on the keyframe) interleaved with 5 publishing it with the next IMU sample (the behaviour before), nothing else running
  record: docking-20261217T055043Z.json
  values: {p50: rows.10.image_to_setpoint_ms_p50, p99: rows.10.image_to_setpoint_ms_p99, spread: rows.10.image_to_setpoint_ms_p99_runs,
           lp50: rows.11.image_to_setpoint_ms_p50, lp99: rows.11.image_to_setpoint_ms_p99, lspread: rows.11.image_to_setpoint_ms_p99_runs,
           kf: rows.10.fusion_keyframe_ms_p99_runs, l0: graph.0.loadavg_1m, l1: graph.9.loadavg_1m}
  figure: "p50 {p50:.1f} ms, p99 {p99:.1f} ms (per run {spread}; goal < 15 ms p99 — not met) vs p50 {lp50:.1f}, p99 {lp99:.1f} ms (per run {lspread}) with the next IMU sample: lower in all 5 rounds; the graph's fusion node's keyframe p99 {kf} ms (goal < 5 ms with the graph running — met in its own health); load {l0:.1f} in the first run, {l1:.1f} in the last"
  command: python -m duav.bench docking --skip-catch --cond-runs 0 --graph-runs 5 --variant "late:fusion.params.estimate_on_keyframe=false" --out docs/results
- what: pipeline latency with the stages ranked downstream first (fusion, strategy, bridge above vision), 5 missions interleaved with 5 as shipped
  record: docking-20261217T055443Z.json
  values: {p99: rows.10.image_to_setpoint_ms_p99, dp99: rows.11.image_to_setpoint_ms_p99, v99: rows.10.vision_ms_p99, dv99: rows.11.vision_ms_p99}
  figure: "p99 {dp99:.1f} ms vs {p99:.1f} ms as shipped — worse: vision, preempted, p99 {dv99:.1f} vs {v99:.1f} ms; graph.yaml keeps equal priorities"
  command: python -m duav.bench docking --skip-catch --cond-runs 0 --graph-runs 5 --variant "downstream:fusion.realtime.priority=21,strategy.realtime.priority=22,fri_bridge.realtime.priority=23" --order-seed 1 --out docs/results
- what: FRI loop at 1 kHz with the whole default graph running, beside the machine floor and the loop without compute-ahead in the same run
  record: fri-20261217T040256Z.json
  values: {miss: rows.1.missed_per_min, fmiss: rows.0.missed_per_min, full: rows.2.missed_per_min,
           p50: rows.1.lat_p50_us, fp50: rows.0.lat_p50_us, fullp50: rows.2.lat_p50_us,
           p99: rows.1.lat_p99_us, fp99: rows.0.lat_p99_us, fullp99: rows.2.lat_p99_us, l0: loadavg_1min.min, l1: loadavg_1min.max}
  figure: "{miss:.0f} misses/min vs the floor's {fmiss:.0f} (goal ≤ the floor's — not met) and {full:.0f} without compute-ahead; latency p50 {p50:.0f} µs (the floor's {fp50:.0f}, the full path {fullp50:.0f}); p99 {p99:.0f} µs vs the floor's {fp99:.0f} (1.11×; goal < 120 µs or ≤ 1.1× the floor — narrowly not met) and {fullp99:.0f} on the full path; load {l0:.0f}–{l1:.0f}"
  command: python -m duav.bench fri --load graph --configs floor fri_rt fri_rt_full --rounds 4 --out docs/results
- what: the same FRI run this stop, on a worse machine (the floor itself 26–524 misses a minute over the run; the last stop's code did as badly right after)
  record: fri-20261217T073537Z.json
  values: {miss: rows.1.missed_per_min, fmiss: rows.0.missed_per_min, full: rows.2.missed_per_min, p99: rows.1.lat_p99_us, fp99: rows.0.lat_p99_us,
           trips: rows.1.krc_trips, l0: loadavg_1min.min, l1: loadavg_1min.max}
  figure: "{miss:.0f} misses/min vs the floor's {fmiss:.0f} (goal — not met) and {full:.0f} without compute-ahead; p99 {p99:.0f} µs vs the floor's {fp99:.0f}; {trips} KRC trips; load {l0:.1f}–{l1:.1f}, the graph's own"
  command: python -m duav.bench fri --load graph --configs floor fri_rt fri_rt_full --rounds 4 --out docs/results
- what: vision on webcam-like images (absolute rule, NEES)
  record: vision-20261216T193056Z.json
  values: {b16: rows.20.rate, w16: rows.20.wrong_abs,
           nmin: rows.22.nees_in_band, c: rows.17.rate, wc: rows.25.rate, wcw: rows.25.wrong_abs, load: machine.loadavg.0}
  figure: "clutter 0.3–0.5 m {c:.0%} detected; the webcam combination (clutter, Bayer, JPEG q75, auto-exposure, white-balance drift) {wc:.0%} detected, {wcw} wrong; 16 px blur {b16:.1%} detected but {w16} wrong poses (goal 0 — not met); NEES in band down to {nmin:.0%} (exposure 0.5; goal ≥ 90 % in every condition — not met); load {load:.0f} (its speed figures: the next row)"
  command: python -m duav.bench vision --frames 600 --out docs/results
- what: vision speed on 720p frames vs the AprilTag 3 library, one thread, interleaved on the same frames (after the measurement of only the blobs still in the running, 2026-12-17)
  record: vision-20261217T015541Z.json
  values: {full: rows.0.ratio_to_tag, fms: rows.0.p50_ms, roi: rows.4.p50_ms, roix: rows.4.ratio_to_tag, clut: rows.5.ratio_to_tag,
           cms: rows.5.p50_ms, tms: rows.5.tag_p50_ms, load: loadavg_1min}
  figure: "full frame {fms:.1f} ms, {full:.2f}× AprilTag 3 (goal ≤ 0.5×, met); ROI tracking {roi:.2f} ms p50, {roix:.2f}× (goal < 1 ms — not met; 3.0 ms before); marker-free clutter {cms:.1f} ms vs {tms:.1f} ms, {clut:.1f}× (goal ≤ 0.5× — not met; 3.8× before); load {load:.1f}"
  command: python -m duav.bench vision --sections a --frames 600 --out docs/results
- what: "resilience matrix on the real graph (every node killed in Watch/Prey/Catch, camera/IMU/FRI-link faults, load, the issue-11 conditions), 39 cells × 10 seeds, judged against truth"
  record: resilience-pooled-20261216T221016Z.json
  values: {p: total.pass, n: total.runs, c: total.cells_all_passed, cn: total.cells, s: total.seeds_per_cell_min,
           ga: total.closed_agree, gn: total.closed_grabs_judged, g: total.closed_agree_%, a: total.agree_%,
           r: total.reacq_fast_%, rf: total.reacq_fast, rn: total.losses, l0: total.load_before_range.0, l1: total.load_before_range.1}
  figure: "{p}/{n} runs passed; {c} of {cn} cells passed on all {s} seeds (goal ≥ 95 % in every cell — not met: the 8 failures are all in seeds 501–505, on code since fixed); strategy and truth agreed on {ga} of {gn} grabs ({g:.1f} %, goal ≥ 99 % — met; the 3 false grabs in seeds 502–503), {a:.1f} % counting aborted attempts; lost tracks re-acquired within 3 s: {rf} of {rn} ({r:.0f} %, goal ≥ 95 % — not met); load {l0:.1f}–{l1:.0f}"
  command: "python -m duav.bench resilience --seeds 1 --first-seed N --out docs/results (N = 501…510), then python -m duav.bench.pool RECORDS --out docs/results"
- what: "the same matrix, ten seeds on one code version (511–520 at e3509ee: every fix above; none used for tuning)"
  record: resilience-pooled-20261217T014145Z.json
  values: {p: total.pass, n: total.runs, c: total.cells_all_passed, cn: total.cells, ga: total.closed_agree,
           gn: total.closed_grabs_judged, a: total.agree_%, r: total.reacq_fast_%, rf: total.reacq_fast,
           rn: total.losses, l: total.load_before_p50}
  figure: "{p}/{n} runs passed; {c} of {cn} cells on all 10 seeds (goal ≥ 95 % in every cell — not met: krc-delay 9/10, a KRC safety trip after ≥ 30 missed replies in 100 ms (a stall on core 1); kill-krc_sim-catch 9/10, a grab made while the KRC was down that the bench could not judge, its judge fixed since); {ga} of {gn} grabs agreed with truth (goal ≥ 99 % — met), {a:.2f} % counting aborts truth would have allowed; re-acquired within 3 s: {rf} of {rn} ({r:.0f} %, goal ≥ 95 % — met; 31 of 33, 94 %, without krc-delay-0.3, where the arm never moves); load p50 {l:.0f}"
  command: "python -m duav.bench resilience --seeds 1 --first-seed N --run-timeout 90 --out docs/results (N = 511…520), then python -m duav.bench.pool RECORDS --out docs/results"
- what: the two cells at 9/10 above, re-run on ten new seeds (521–530) on the current code
  record: resilience-20261217T072750Z.json
  values: {a: rows.0.pass, an: rows.0.runs, b: rows.1.pass, bn: rows.1.runs, sa: rows.0.max_step_mm, sb: rows.1.max_step_mm, d: rows.1.disagree}
  figure: "krc-delay {a}/{an}, kill-krc_sim-catch {b}/{bn} (goal ≥ 95 % in every cell — met for these two; with the 37 other cells at 10/10 on 511–520, every cell has a ten-seed set at 10/10, on two code versions); no KRC trip, largest commanded step {sa:.2f} / {sb:.2f} mm a cycle; {d} disagreement with truth, an abort while the KRC was dead, no false grab"
  command: python -m duav.bench resilience --cells krc-delay,kill-krc_sim-catch --seeds 10 --first-seed 521 --run-timeout 90 --out docs/results
