"""``shoal netem``: the acoustic medium between live vehicles, and the owner of the fleet clock."""

from __future__ import annotations

from fleet import runtime
from fleet.clocks.process import run_live
from fleet.common import (
    DEFAULT_NETEM,
    EXIT_CLOCK,
    EXIT_OK,
    EXIT_RUNTIME,
    EXIT_WITHOUT,
    add_scenario_args,
    add_zenoh_args,
    float_arg,
    live_session,
    load_scenario,
    log,
    print_config,
    rtf_arg,
    rtf_text,
    zenoh_settings,
)
from fleet.compose import compose
from shoal.clock import s_to_ns

OPTIONAL_ROLES = ("recorder", "viewer")


def register(sub) -> None:
    n = sub.add_parser(
        "netem", help="the acoustic medium between live vehicles, and the fleet clock",
        description="Relay every vehicle's frames through the scenario's channel (delay, outages, "
        "loss) and publish each fate; own the fleet clock. --rtf X paces it (t_sim = (wall - epoch) x "
        "X); --rtf max runs the fleet in lockstep, as fast as its slowest process, with every fate "
        "and nav sample equal to `shoal sim`'s. A restarted netem joins the clock the fleet runs.",
    )
    n.add_argument("--scenario", "-s", required=True, metavar="SCENARIO",
                   help="the scenario TOML the fleet runs, e.g. scenarios/paper.toml (the same file, and "
                   "--set, as every other process)")
    n.add_argument("--rtf", type=rtf_arg, default=1.0, metavar="X|max",
                   help="real-time factor, simulated seconds per wall second (0.01 to 10000; default 1), "
                   "or 'max': lockstep")
    n.add_argument("--ready-timeout-s", type=float_arg(strictly_positive=False), default=30.0,
                   metavar="S", help="wait this long for the scenario's vehicles (and --wait-for, --require) "
                   "before starting the clock (default 30)")
    n.add_argument("--lookahead-ms", type=float_arg(strictly_positive=False, most=10_000), default=20.0,
                   metavar="MS",
                   help="paced: a delivery whose fate waits on later frames (collisions, half-duplex, TDMA) "
                   "is released this much wall time before its arrival; receivers hold it until then "
                   "(default 20). Other deliveries are released the moment their frame comes.")
    n.add_argument("--wait-for", action="append", default=[], choices=OPTIONAL_ROLES,
                   help="also wait for this process before starting the clock (start without it if it "
                   "does not come)")
    n.add_argument("--require", action="append", default=[], choices=OPTIONAL_ROLES,
                   help="do not start without this process: after --ready-timeout-s, exit 1 and say so "
                   "(a run meant to be recorded must not run unrecorded)")
    n.add_argument("--exit-at-end", action="store_true",
                   help="paced: exit once the clock is past clock.duration_s and no vehicle is still running "
                   "(one behind the clock or told to run longer: at most 30 s of wall time more); default: "
                   "run until stopped, for vehicles added later. A lockstep run always ends at the end.")
    n.add_argument("--lease-s", type=float_arg(strictly_positive=True, most=3600), default=None, metavar="S",
                   help="lockstep: drop a live process that has not finished a window after S seconds of "
                   "wall time (the run then exits 5: it is not the discrete one). Default: a live process is "
                   "waited for, however slow (netem names it every 5 s); one that dies goes when its link "
                   "closes, a frozen one within the 5 s session lease")
    add_scenario_args(n)
    add_zenoh_args(n, listen=[DEFAULT_NETEM], connect=[], tls_id="netem")
    n.set_defaults(func=run)


def run(args) -> int:
    scn, _ = load_scenario(args, plugins=False)
    if args.print_config:
        return print_config(scn)
    lockstep = args.rtf is None
    end_ns = s_to_ns(scn.clock.duration_s) if (args.exit_at_end or lockstep) else None
    listen = zenoh_settings(args).listen
    with live_session(args) as (bus, stop), \
            runtime.published(scn.fleet.name, listen, args.scenario, rtf_text(args.rtf), log):
        lead_ns = 0 if lockstep else int(args.lookahead_ms * 1e6 * args.rtf)
        comp = compose(scn, bus, medium=True, lead_ns=lead_ns, paced_rtf=None if lockstep else args.rtf,
                       secure=bool(args.tls))
        channel = comp.medium.channel
        log(f"netem: fleet {scn.fleet.name}, rtf {rtf_text(args.rtf)}, listening on "
            f"{', '.join(listen)}")
        if not lockstep and channel.final_horizon_ns(0) is not None:
            log(f"netem: lookahead {args.lookahead_ms:g} ms of wall time ({lead_ns * 1e-9:g} s of simulation "
                "time): a delivery whose fate waits on later frames leaves that long before its arrival")
        if channel.cfg.mac.kind == "tdma":
            how = " (computed: airtime + latency + max propagation + guard)" \
                if channel.cfg.mac.slot_s is None else ""
            log(f"netem: TDMA slot {channel.slot_ns * 1e-9:.3f} s{how}, "
                f"cycle {channel.cycle_ns * 1e-9:.3f} s")
        elif channel.cfg.mac.kind == "slotted-aloha":
            how = " (computed: a coordination frame's airtime + guard)" \
                if channel.cfg.mac.slot_s is None else ""
            log(f"netem: slotted ALOHA, slot {channel.slot_ns * 1e-9:.3f} s{how}")
        try:
            out = run_live(comp, bus, scn, stop, log, rtf=args.rtf, end_ns=end_ns,
                           wait_for=tuple(args.wait_for), require=tuple(args.require),
                           ready_timeout_s=args.ready_timeout_s, lease_s=args.lease_s, secure=bool(args.tls))
        finally:
            comp.close()
        st = channel.stats
        if out.why == "end" and not lockstep:
            log(f"netem: the run ended at t = {end_ns * 1e-9:g} s")
        log(f"netem: stopped ({out.why or 'signal'}); {st.frames} frames, {st.delivered} delivered, "
            f"dropped {dict(st.dropped)}" + (f"; {comp.medium.ranges_unknown} fates recorded without a range "
                                              "(a receiver's nav came after the frame's deadline)"
                                              if comp.medium.ranges_unknown else ""))
    if out.clock_refused:
        return EXIT_CLOCK
    if lockstep and out.went_without:
        log(f"netem: the lockstep run went on without {', '.join(out.went_without)}: its results are not "
            f"the discrete run's (exit {EXIT_WITHOUT})")
        return EXIT_WITHOUT
    return EXIT_RUNTIME if out.why == "refused" else EXIT_OK
