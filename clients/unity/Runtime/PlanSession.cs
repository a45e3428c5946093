// A planning link for a frame loop (a MonoBehaviour's Update): one plan in flight at a time over
// the WebSocket stream (HTTP when asked), reconnection with backoff, a connection
// state, the age of the last answer, and a pressure command that is safe in both directions: it
// never shows a stale plan as fresh (the age is read from the clock whenever the command is
// read), past SafeAfterSeconds without an answer it ramps to a documented safe command, and no
// bundle's command moves faster than MaxRate (the valves' rate, from /v1/model) in any command
// kind: a fresh answer far from the command is slewed to (Slewing), leaving Safe is a gentler
// ramp (SafeRampKPaPerSecond, Ramp). In a rendering session with RenderingLead the service's
// valve leads pass instead: Plan, Slewing and Hold keep each command within MaxRate x
// ValveTimeConstant of the valves' modelled pressure (a step of at most MaxRate x (dt + 2 tau)),
// so the modelled valves never need more than MaxRate; Safe and Ramp keep the gentle ramp.
using System;
using System.Diagnostics;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    /// <summary>Connecting: opening the stream. Connected: answers are fresh. Stale: the link is
    /// up but no answer came for StaleAfterSeconds. Disconnected: no link; retrying with backoff.
    /// Refused: the service's model showed this session's settings wrong (a SafePressure outside
    /// its supply, a ramp too slow for it): no plan is asked for again, LastError says what to
    /// change, and the command is Safe; make a new session with mended settings.
    /// </summary>
    public enum ConnectionState
    {
        Disconnected,
        Connecting,
        Connected,
        Stale,
        Refused,
    }

    /// <summary>Where the command's pressures come from.</summary>
    public enum CommandKind
    {
        /// <summary>No plan to follow: no answer with pressures for SafeAfterSeconds, none yet,
        /// or the frame code failed (Fault). The pressures ramp to SafePressure.</summary>
        Safe,
        /// <summary>The last plan, older than StaleAfterSeconds: held (and still approached at
        /// MaxRate, or at the ramp rate when leaving Safe, if the command had not reached it). In
        /// a rendering session the plan its answer led to (render.plan_pressure_a/b), not the
        /// lead: a lead held past its frame would drive the valves past the plan.</summary>
        Hold,
        /// <summary>The last plan, fresh, commanded as it is (the command equals its pressures).
        /// </summary>
        Plan,
        /// <summary>Leaving Safe: a fresh plan that the pressures move to at
        /// SafeRampKPaPerSecond from where they were (the first answer, the first after an outage
        /// or a fault that made the command Safe), until the command is within one frame of
        /// MaxRate of the plan; then Plan (or Slewing).</summary>
        Ramp,
        /// <summary>A fresh plan further from the command than MaxRate allows in this frame (an
        /// answer far from the last one, a plan moving faster than the valves): the pressures
        /// move to it at MaxRate [kPa/s] (in a rendering session with RenderingLead the valves'
        /// modelled pressure does, the command within MaxRate x ValveTimeConstant of it); Plan
        /// once they reach it.</summary>
        Slewing,
    }

    /// <summary>PlanSession's settings; times in seconds, pressures in kPa. The defaults are
    /// assumptions for pneumatic valves at 50-100 Hz, not measured values: set them for the rig.
    /// </summary>
    [Serializable]
    public class SessionOptions
    {
        /// <summary>Plan age after which the state is Stale and the command Hold [s]. A plan's age
        /// counts from when its request was sent: the pose it was planned for is that old.</summary>
        public double StaleAfterSeconds = 0.25;
        /// <summary>Plan age after which the command ramps to SafePressure [s].</summary>
        public double SafeAfterSeconds = 0.5;
        /// <summary>The safe command: both bundles of every joint at this pressure [kPa]. The
        /// default 0 vents the muscles: the arm goes limp and the wearer's own arm carries it.
        /// </summary>
        public double SafePressure = 0.0;
        /// <summary>The gentle ramp for Safe [kPa/s]: down (or up) to SafePressure, and, leaving
        /// Safe, up (or down) to a plan (the first answer, the first after an outage or a fault
        /// that made the command Safe). Never faster than MaxRate. No pressure step either way.
        /// The default 600 kPa/s (a fifth of the packaged valve rate) brings a plan anywhere in
        /// the 0-600 kPa supply range within a second of the first answer.</summary>
#if UNITY_5_3_OR_NEWER
        [UnityEngine.Tooltip("The gentle ramp [kPa/s]: down to SafePressure, and up to a plan when leaving Safe; "
                             + "never faster than MaxRate")]
#endif
        public double SafeRampKPaPerSecond = 600.0;
        /// <summary>The most any bundle's command moves per second [kPa/s], in every command kind
        /// (Plan included): a plan further away than MaxRate x the frame's time is approached at
        /// this rate (Slewing). In a rendering session with RenderingLead it bounds the valves'
        /// modelled pressure instead (each command within MaxRate x ValveTimeConstant of it). 0 (the default): the service's valve rate, GET /v1/model's
        /// actuator.valve_max_rate, fetched once before the first plan (3000 kPa/s with the
        /// packaged parameters, ASSUMED there). A value > 0 is used as set.</summary>
#if UNITY_5_3_OR_NEWER
        [UnityEngine.Tooltip("The most a bundle's command moves per second, in every state [kPa/s] (rendering sessions "
                             + "with RenderingLead: the valves' modelled pressure); 0: the service's valve rate "
                             + "(/v1/model actuator.valve_max_rate, fetched on connect). A value > 0 wins")]
#endif
        public double MaxRate = 0.0;
        /// <summary>The highest pressure a bundle may be commanded [kPa]: an answer with a
        /// pressure above it (or below the service's actuator.pressure_min, 0 kPa when not
        /// fetched) is not commanded, whatever its status (a service with another parameter file,
        /// a bug). 0 (the default): the service's supply pressure, GET /v1/model's
        /// actuator.pressure_max, fetched once with the valve rate (600 kPa with the packaged
        /// parameters). A value > 0 is used as set: the rig's supply, which no plan may exceed.
        /// </summary>
#if UNITY_5_3_OR_NEWER
        [UnityEngine.Tooltip("The highest pressure a bundle may be commanded [kPa]; an answer above it is not followed. "
                             + "0: the service's supply pressure (/v1/model actuator.pressure_max)")]
#endif
        public double PressureMax = 0.0;
        /// <summary>First reconnect delay [s]; doubles per failure up to ReconnectMaxSeconds, with
        /// jitter (each delay is drawn from [d/2, d]).</summary>
        public double ReconnectMinSeconds = 0.25;
        public double ReconnectMaxSeconds = 5.0;
        /// <summary>At most one log line per kind of trouble per this many seconds [s].</summary>
        public double LogEverySeconds = 5.0;
        /// <summary>Plan over the WebSocket stream (false: over HTTP). Every platform has the
        /// stream; in a WebGL player it is the browser's WebSocket (Plugins/WebGL's .jslib).
        /// </summary>
        public bool UseStream = true;
        /// <summary>Plan in the service's rendering session (docs/api.md): every stream message
        /// carries `render` (the caller's StreamRequest.Render when it has one: its Qd [rad/s],
        /// intended HandVelocity [m/s] and HandAcceleration [m/s^2]; else an empty one, and the
        /// service estimates the joint velocities from q and t), and the service answers the
        /// valves' command that leads to the plan, with the arm's inverse dynamics of the
        /// intended motion fed forward (only for an intended motion it is sent: HandVelocity,
        /// HandAcceleration); each new stream opens a new session. With RenderingLead (the
        /// default) the lead passes: the valves' modelled pressure moves no faster than MaxRate
        /// and each command stays within MaxRate x ValveTimeConstant of it (RenderingLead false:
        /// the command itself at MaxRate, which cuts the lead's steps). Needs the stream: over HTTP the plans are as without it (said once). Default false:
        /// plans at the sensed pose, as before.</summary>
#if UNITY_5_3_OR_NEWER
        [UnityEngine.Tooltip("Plan in the service's rendering session (stream only): the service keeps the arm's state, "
                             + "leads the valves and feeds the intended motion's dynamics forward")]
#endif
        public bool RenderingSession = false;
        /// <summary>Rendering sessions only: the valves' time constant [s] of the session's model
        /// of them (a first-order lag with the rate MaxRate, the law the service's lead inverts).
        /// The service's answers there are valve leads: commands that run ahead of the valves'
        /// pressure by up to MaxRate x this, so that the valves' lag makes the plan on time (a
        /// step of such a command is larger than MaxRate x the frame's time, by design). With
        /// RenderingLead the session bounds the pressure that model gives for its own commands,
        /// not the command: that pressure moves no faster than MaxRate, and each bundle's command
        /// stays within MaxRate x ValveTimeConstant of it. 0 (the default): GET /v1/model's
        /// actuator.valve_time_constant, fetched with the rate (30 ms with the packaged
        /// parameters, ASSUMED there). A value > 0 (at most SettingsCheck.MaxValveTimeConstant)
        /// is used as set. A command then steps at most MaxRate x (the time since the last read
        /// + 2 ValveTimeConstant) between two reads, and not at all without time passing. The
        /// bound rests on the model: valves faster than it (a real lag shorter than this) move
        /// up to MaxRate x this / their lag (RenderingLead false bounds the command itself).
        /// </summary>
#if UNITY_5_3_OR_NEWER
        [UnityEngine.Tooltip("Rendering sessions: the valves' time constant [s] of the lead's bound; 0: the service's "
                             + "(/v1/model actuator.valve_time_constant)")]
#endif
        public double ValveTimeConstant = 0.0;
        /// <summary>Rendering sessions only (default true): let the service's valve lead through,
        /// bounded by the valves' modelled pressure (ValveTimeConstant). False: the command itself
        /// moves no faster than MaxRate, as outside a rendering session, which cuts the lead's
        /// steps (in the service's simulation, 0.3 m/s on the default scene: 4.0 % RMS of the
        /// band's swing where the lead gives 1.42 %).</summary>
        public bool RenderingLead = true;

        /// <summary>A copy of these settings: PlanSession keeps one, read once when it is made,
        /// so a settings asset edited while it runs (an inspector, a script) cannot change its
        /// safety rules under it. Make a new session to use new settings.</summary>
        public SessionOptions Copy() { return (SessionOptions)MemberwiseClone(); }
    }

    /// <summary>Call Tick once per frame from the main thread; read the command with
    /// ReadCommand (or Command, PressureA, PressureB), from the main thread or another one (the
    /// session locks). Every read works the command out from the clock first, so a frame loop
    /// that stopped calling Tick still sees Hold, then Safe and the ramp.</summary>
    public sealed class PlanSession : IDisposable
    {
        readonly ExoserveClient client;
        readonly SessionOptions options;
        readonly Func<double> clock;
        readonly RateLimitedLog log;
        readonly CancellationTokenSource lifetime = new CancellationTokenSource();
        readonly Random jitter = new Random();
        readonly InFlight<PlanStream> connecting;
        readonly InFlight<PlanResponse> planning;
        readonly InFlight<ModelInfo> modelFetch;
        double maxRate = double.NaN;  // kPa/s: options.MaxRate, or the service's once fetched
        double pressureMin;           // kPa: the service's actuator.pressure_min once fetched, else 0
        double pressureMax = double.NaN;  // kPa: options.PressureMax, or the service's once fetched
        double valveTau = double.NaN;     // s: options.ValveTimeConstant, or the service's once fetched
        // The valves' pressure by the session's model of them (lag valveTau, rate maxRate) under
        // the commands it gave, at lastUpdate [kPa]: what a rendering session's lead is bounded by.
        readonly double[] modelA = new double[4];
        readonly double[] modelB = new double[4];
        readonly Func<double> rawClock;
        readonly object clockGate = new object();
        readonly Stopwatch watch = Stopwatch.StartNew();  // real time since the session was made
        double lastClock = double.NaN;   // the last good reading of the clock [s]
        double lastReal;                 // watch's reading then [s]
        bool clockBroken;                // since then the time is lastClock + watch's time since
        bool clockSaid;
        bool renderSaid;  // a caller's Render outside a rendering session, said once
        double lastT = double.NegativeInfinity;  // the last `t` sent [s]
        readonly bool useStream;
        readonly object gate = new object();
        readonly double[] pressureA = new double[4];
        readonly double[] pressureB = new double[4];
        readonly double[] planA = new double[4];  // the followed plan's pressures, copied [kPa]
        readonly double[] planB = new double[4];
        // What Hold goes to [kPa]: the plan's pressures, or in a rendering session the plan its
        // lead leads to (render.plan_pressure_a/b): a lead held past its frame overdrives the valves.
        readonly double[] heldA = new double[4];
        readonly double[] heldB = new double[4];
        double safePressure;  // options.SafePressure, within the supply range once it is known [kPa]
        string refusedSettings;  // settings the service's model showed wrong: no plan is asked for
        // The `previous` sent with smooth requests: the command's pressures when sent.
        readonly Previous commanded = new Previous { PressureA = new double[4], PressureB = new double[4] };
        PlanStream stream;
        bool streamUsed;           // a plan went out on this stream
        bool leavingSafe = true;   // the command was Safe since it last reached a plan: gentle ramp
        double retryAt = double.NegativeInfinity;
        int failures;
        bool linkUp;
        bool disposed;
        long sequence;             // requests sent so far; the one in flight is number `sequence`
        double sentAt;             // when the one in flight went out
        double answerAskedAt = double.NegativeInfinity;  // when the latest answer's request went out
        PlanResponse plan;         // the answer the command follows (it has pressures)
        double planAskedAt = double.NegativeInfinity;
        long faultFloor;           // answers to requests up to this number are not commanded
        double lastUpdate = double.NaN;
        CommandKind command;
        ConnectionState state;

        /// <param name="client">the client: its timeout bounds each plan and each attempt to open
        /// the stream; past it the stream is dropped and reopened (0.5 s suits a frame loop)</param>
        /// <param name="options">settings; null: the defaults</param>
        /// <param name="log">where rate-limited warnings go; null: nowhere</param>
        /// <param name="clock">seconds, monotonic; null: a Stopwatch. A reading that is not
        /// finite, or earlier than the one before, is not used: from then on the session keeps
        /// its own Stopwatch, continuing from the last good reading, and says so (LastError, the
        /// log), so the plan's age still grows and the command still turns Hold, then Safe.</param>
        /// <exception cref="ArgumentNullException">no client</exception>
        /// <exception cref="ArgumentOutOfRangeException">settings SettingsCheck.SessionProblems
        /// refuses (its words say what to change)</exception>
        public PlanSession(ExoserveClient client, SessionOptions options = null, Action<string> log = null,
                           Func<double> clock = null)
        {
            if (client == null) throw new ArgumentNullException("client");
            this.client = client;
            // A copy: the rules below hold for the session's whole life.
            this.options = options == null ? new SessionOptions() : options.Copy();
            var problems = SettingsCheck.SessionProblems(this.options);
            if (problems.Count > 0) throw new ArgumentOutOfRangeException("options", string.Join("; ", problems.ToArray()));
            if (clock == null)
            {
                var watch = Stopwatch.StartNew();
                clock = () => watch.Elapsed.TotalSeconds;
            }
            rawClock = clock;
            this.clock = ReadClock;
            this.log = new RateLimitedLog(log, this.options.LogEverySeconds, this.clock);
            connecting = new InFlight<PlanStream>(this.clock);
            planning = new InFlight<PlanResponse>(this.clock);
            modelFetch = new InFlight<ModelInfo>(this.clock);
            if (this.options.MaxRate > 0) maxRate = this.options.MaxRate;
            if (this.options.PressureMax > 0) pressureMax = this.options.PressureMax;
            if (this.options.ValveTimeConstant > 0) valveTau = this.options.ValveTimeConstant;
            useStream = this.options.UseStream;
            if (this.options.RenderingSession && !useStream)
                this.log.Write("rendering", "exoserve: " + RenderingNeedsStreamNote);
            safePressure = this.options.SafePressure;
            for (int i = 0; i < 4; i++) pressureA[i] = pressureB[i] = modelA[i] = modelB[i] = safePressure;
            command = CommandKind.Safe;
            state = ConnectionState.Disconnected;
        }

        /// <summary>The caller's clock [s] while it reads finite and does not go back; after
        /// that, the session's own Stopwatch from the last good reading (said once).</summary>
        double ReadClock()
        {
            lock (clockGate)
            {
                double real = watch.Elapsed.TotalSeconds;
                if (!clockBroken)
                {
                    double now;
                    try { now = rawClock(); }
                    catch (Exception) { now = double.NaN; }
                    // (beyond 1e12 s, 30,000 years, a second is below the reading's rounding)
                    bool finite = !double.IsNaN(now) && !double.IsInfinity(now) && Math.Abs(now) <= 1e12;
                    if (finite && (double.IsNaN(lastClock) || now >= lastClock))
                    {
                        lastClock = now;
                        lastReal = real;
                        return now;
                    }
                    if (finite && now >= lastClock - ClockSlack)
                    {
                        return lastClock;  // a clock slewed back a little (NTP): held (lastReal kept)
                    }
                    clockBroken = true;
                    var inv = System.Globalization.CultureInfo.InvariantCulture;
                    ClockProblem = "the clock read " + now.ToString("R", inv)
                                   + (double.IsNaN(lastClock) ? "" : " s after " + lastClock.ToString("R", inv))
                                   + " s (not finite, or back by more than " + ClockSlack + " s): the session's own "
                                   + "Stopwatch keeps the time from the last good reading on";
                    if (double.IsNaN(lastClock))
                    {
                        lastClock = 0.0;
                        lastReal = real;
                    }
                }
                // the real time since the last good reading, added to it: no time is lost
                return lastClock + (real - lastReal);
            }
        }

        /// <summary>How far back [s] a clock reading may be and still be taken (as the reading
        /// before it): a clock slewed by NTP steps back by microseconds.</summary>
        public const double ClockSlack = 1e-3;

        /// <summary>Why the session stopped reading the caller's clock (its own Stopwatch keeps
        /// the time since), or null.</summary>
        public string ClockProblem { get; private set; }

        /// <summary>The link, worked out from the clock now.</summary>
        public ConnectionState State
        {
            get
            {
                lock (gate)
                {
                    Refresh(clock());
                    return state;
                }
            }
        }

        /// <summary>The command's kind, worked out from the clock now.</summary>
        public CommandKind Command
        {
            get
            {
                lock (gate)
                {
                    Refresh(clock());
                    return command;
                }
            }
        }

        /// <summary>The command's bundle-a pressures [kPa], 4, worked out from the clock now: a
        /// copy (writing into it changes nothing commanded; ReadCommand fills arrays of yours
        /// without allocating). They start at SafePressure.</summary>
        public double[] PressureA
        {
            get
            {
                lock (gate)
                {
                    Refresh(clock());
                    return (double[])pressureA.Clone();
                }
            }
        }

        /// <summary>The command's bundle-b pressures [kPa], 4 (see PressureA).</summary>
        public double[] PressureB
        {
            get
            {
                lock (gate)
                {
                    Refresh(clock());
                    return (double[])pressureB.Clone();
                }
            }
        }

        /// <summary>Work the command out from the clock now and copy its pressures [kPa] into
        /// <paramref name="a"/> and <paramref name="b"/> (4 each), all at one instant: what a
        /// valve controller sends. Returns the command's kind.</summary>
        public CommandKind ReadCommand(double[] a, double[] b)
        {
            if (a == null || a.Length < 4 || b == null || b.Length < 4)
                throw new ArgumentException("ReadCommand needs two arrays of 4 pressures");
            lock (gate)
            {
                Refresh(clock());
                Array.Copy(pressureA, a, 4);
                Array.Copy(pressureB, b, 4);
                return command;
            }
        }

        /// <summary>The last answer (null before the first); its status is the plan's, so read
        /// Command and State for whether it still holds.</summary>
        public PlanResponse LastAnswer { get { return planning.Value; } }

        /// <summary>The answer whose pressures the command follows (Plan, Ramp, Hold), or null
        /// (Safe). Its Status may be other than Ok: saturated_*, approximate and timed_out answers
        /// carry a stable, torque-balanced plan, infeasible the closest pressures, rate_limited
        /// the reachable plan closest to the target (torque left unbalanced); an answer
        /// without 4 finite pressures per side is never followed (the command keeps the plan
        /// before it, which ages).</summary>
        public PlanResponse CommandPlan
        {
            get
            {
                lock (gate)
                {
                    Refresh(clock());
                    return command == CommandKind.Safe ? null : plan;
                }
            }
        }

        /// <summary>Seconds since the request of the last answer was sent (the age of the pose it
        /// was planned for); +Infinity before the first.</summary>
        public double AnswerAge
        {
            get
            {
                lock (gate) return planning.Value == null ? double.PositiveInfinity : clock() - answerAskedAt;
            }
        }

        /// <summary>The most a bundle's command moves per second now [kPa/s] (in a LeadBounded
        /// session, the valves' modelled pressure: the command leads it by at most MaxRate x
        /// ValveTimeConstant): SessionOptions.MaxRate if set (> 0), else the service's valve
        /// rate (GET /v1/model's actuator.valve_max_rate) once fetched; NaN before (no plan is
        /// asked for until it is known).</summary>
        public double MaxRate { get { lock (gate) return maxRate; } }

        /// <summary>MaxRate came from the service's /v1/model (not from the settings).</summary>
        public bool MaxRateFromService { get; private set; }

        /// <summary>Whether the service's valve lead is bounded by the valves' modelled pressure
        /// (a rendering session over the stream with RenderingLead), not by MaxRate x the frame's
        /// time on the command.</summary>
        public bool LeadBounded { get { return Rendering && options.RenderingLead; } }

        /// <summary>The valves' time constant [s] of the lead's bound: SessionOptions
        /// .ValveTimeConstant if set (> 0), else the service's (GET /v1/model's
        /// actuator.valve_time_constant) once fetched for a LeadBounded session; NaN before.</summary>
        public double ValveTimeConstant { get { lock (gate) return valveTau; } }

        /// <summary>Work the command out from the clock now and copy the valves' pressures [kPa]
        /// by the session's model of them (a first-order lag of ValveTimeConstant, at most
        /// MaxRate) under the commands it gave into <paramref name="a"/> and <paramref name="b"/>
        /// (4 each). A LeadBounded session keeps the command within MaxRate x ValveTimeConstant
        /// of these while it follows a plan (Plan, Slewing, Hold; Safe and Ramp move the
        /// command at the gentle ramp, which the model trails by less); without a rate or a
        /// time constant they are the command.</summary>
        public void ReadValveModel(double[] a, double[] b)
        {
            if (a == null || a.Length < 4 || b == null || b.Length < 4)
                throw new ArgumentException("ReadValveModel needs two arrays of 4 pressures");
            lock (gate)
            {
                Refresh(clock());
                Array.Copy(modelA, a, 4);
                Array.Copy(modelB, b, 4);
            }
        }

        /// <summary>The last failure's message (a refused request's detail, a timeout, a fault of
        /// the frame code), else the clock's problem (ClockProblem), or null.</summary>
        public string LastError
        {
            get { return lastError ?? ClockProblem; }
            private set { lastError = value; }
        }

        string lastError;

        /// <summary>Over the stream (true) or HTTP (false).</summary>
        public bool UsesStream { get { return useStream; } }

        /// <summary>What a session that asked for the rendering session says over HTTP.</summary>
        public const string RenderingNeedsStreamNote =
            "the rendering session needs the plan stream; over HTTP each plan is at the sensed pose, with no valve "
            + "lead and no feedforward";

        /// <summary>The messages go to the service's rendering session (RenderingSession over the
        /// stream).</summary>
        public bool Rendering { get { return useStream && options.RenderingSession; } }

        /// <summary>A plan or an attempt to open the stream is in flight.</summary>
        public bool Waiting { get { return planning.Busy || connecting.Busy; } }

        /// <summary>The JSON of the last plan request sent, exactly as sent (null before the
        /// first).</summary>
        public string LastSentJson { get; private set; }

        public int Sent { get; private set; }
        public int Answered { get; private set; }
        /// <summary>Streams opened so far (1 + the reconnections).</summary>
        public int Connections { get; private set; }
        /// <summary>Attempts to open the stream so far.</summary>
        public int ConnectAttempts { get; private set; }
        /// <summary>Calls of Tick so far.</summary>
        public long Ticks { get; private set; }
        /// <summary>Calls of Fault so far.</summary>
        public int Faults { get; private set; }
        public RateLimitedLog Log { get { return log; } }

        /// <summary>Once per frame, from the main thread: collect what finished, reconnect when
        /// due, send <paramref name="request"/> if nothing is in flight (it is serialised here, so
        /// the caller may change it afterwards; with objective smooth and no Previous of its own,
        /// the command's pressures go as its `previous` over HTTP and on the first message of
        /// each stream, when the command is a plan's (Plan, Slewing, Hold; never Safe's 0 kPa);
        /// on the stream every message carries `t`, the session's clock, unless the caller's
        /// StreamRequest has its own, and with SessionOptions.RenderingSession a `render` part,
        /// the caller's or an empty one; outside a rendering session a caller's Render is not
        /// sent, said once in the log), and update State, Command and the pressures. Before the
        /// first plan it fetches GET /v1/model once for MaxRate and the supply range (unless both
        /// MaxRate and PressureMax are set, and in a LeadBounded session ValveTimeConstant too;
        /// a fetch also takes the service's pressure_min). Never throws and never blocks.</summary>
        public void Tick(PlanRequest request)
        {
            lock (gate)
            {
                double now = clock();
                if (ClockProblem != null && !clockSaid)
                {
                    clockSaid = true;
                    log.Write("clock", "exoserve: " + ClockProblem);
                }
                if (disposed)
                {
                    Refresh(now);
                    return;
                }
                Ticks++;
                try
                {
                    Collect(now);
                    Refresh(now);
                    if (request != null) Send(request, now);
                }
                catch (Exception e)  // a bug of ours must not stop the frame loop either
                {
                    LastError = e.Message;
                    log.Write("tick", "exoserve: " + e);
                }
                Refresh(now);
            }
        }

        /// <summary>The frame code around the session failed (its request could not be built, a
        /// Transform is missing, an exception in Update): call this instead of Tick. The command
        /// turns Safe at once and ramps to SafePressure; answers to requests sent before now are
        /// not commanded, so the pressures of a pose the frame code no longer vouches for are
        /// dropped. The next Tick with a request plans again, and the command ramps up to that
        /// plan. Never throws.</summary>
        public void Fault(Exception error)
        {
            lock (gate)
            {
                double now = clock();
                faultFloor = sequence;
                plan = null;
                leavingSafe = true;
                Faults++;
                if (!disposed)
                {
                    try { Collect(now); }
                    catch (Exception e) { log.Write("tick", "exoserve: " + e); }
                }
                var why = error == null ? "unknown error" : error.GetType().Name + ": " + error.Message;
                LastError = "the frame code failed (" + why + "): commanding the safe pressures";
                log.Write("fault", "exoserve: " + LastError);
                Refresh(now);
            }
        }

        void Collect(double now)
        {
            switch (connecting.Poll())
            {
                case Outcome.Answered:
                    stream = connecting.Value;
                    streamUsed = false;
                    Connections++;
                    linkUp = true;
                    break;
                case Outcome.Failed:
                    if (!(connecting.Error is OperationCanceledException) || !lifetime.IsCancellationRequested)
                        Failed(connecting.Error, now);
                    break;
            }
            switch (modelFetch.Poll())
            {
                case Outcome.Answered:
                    var actuator = modelFetch.Value == null ? null : modelFetch.Value.Actuator;
                    double rate = actuator == null ? double.NaN : actuator.ValveMaxRate;
                    double tau = actuator == null ? double.NaN : actuator.ValveTimeConstant;
                    double low = actuator == null ? double.NaN : actuator.PressureMin;
                    double high = actuator == null ? double.NaN : actuator.PressureMax;
                    var missing = new System.Collections.Generic.List<string>();
                    if (!(maxRate > 0) && !(rate > 0 && !double.IsInfinity(rate)))
                        missing.Add("no valve rate (actuator.valve_max_rate = " + rate + "): set SessionOptions.MaxRate [kPa/s]");
                    bool needTau = LeadBounded && !(valveTau > 0);
                    if (needTau && !(tau > 0 && tau <= SettingsCheck.MaxValveTimeConstant))
                        missing.Add("no valve time constant (actuator.valve_time_constant = " + tau
                                    + " s): set SessionOptions.ValveTimeConstant [s]");
                    bool range = SettingsCheck.IsSupplyRange(low, high);
                    if (!(pressureMax > 0) && !range)
                        missing.Add("no supply range (actuator.pressure_min = " + low + ", pressure_max = " + high
                                    + "): set SessionOptions.PressureMax [kPa]");
                    if (missing.Count > 0)
                    {
                        Failed(new Exception("GET /v1/model gave " + string.Join(" and ", missing.ToArray())), now);
                        break;
                    }
                    if (!(maxRate > 0))
                    {
                        maxRate = rate;
                        MaxRateFromService = true;
                    }
                    if (needTau) valveTau = tau;
                    if (range)
                    {
                        pressureMin = low;
                        if (!(pressureMax > 0)) pressureMax = high;
                    }
                    double span = pressureMax - pressureMin;
                    double ramp = Math.Min(options.SafeRampKPaPerSecond, maxRate);
                    if (ramp < span / SettingsCheck.MaxRampSeconds)
                    {
                        Refuse("the gentle ramp (SafeRampKPaPerSecond " + options.SafeRampKPaPerSecond
                               + ", MaxRate " + maxRate + " kPa/s) would take longer than "
                               + SettingsCheck.MaxRampSeconds + " s across the service's " + span
                               + " kPa supply: no plan is asked for; raise it to at least "
                               + span / SettingsCheck.MaxRampSeconds + " kPa/s");
                    }
                    if (options.SafePressure < pressureMin)
                    {
                        // Below the supply's floor the valves cannot go: the floor is the safe command.
                        safePressure = pressureMin;
                        log.Write("settings", "exoserve: SafePressure " + options.SafePressure + " kPa is below the service's "
                                              + "pressure_min, " + pressureMin + " kPa: the safe command is " + pressureMin + " kPa");
                    }
                    else if (options.SafePressure > pressureMax)
                    {
                        // The safe command within the supply (a valve cannot go beyond it), and
                        // no plan until the settings agree with the rig.
                        safePressure = Math.Min(Math.Max(options.SafePressure, pressureMin), pressureMax);
                        Refuse("SessionOptions.SafePressure (" + options.SafePressure
                               + " kPa) is outside the service's supply range " + pressureMin + "-" + pressureMax
                               + " kPa: no plan is asked for; set it within (the safe command is held at "
                               + safePressure + " kPa)");
                    }
                    break;
                case Outcome.Failed:
                    if (!(modelFetch.Error is OperationCanceledException) || !lifetime.IsCancellationRequested)
                        Failed(modelFetch.Error, now);
                    break;
            }
            switch (planning.Poll())
            {
                case Outcome.Answered:
                    Answered++;
                    failures = 0;
                    linkUp = true;
                    LastError = null;
                    answerAskedAt = sentAt;
                    var answer = planning.Value;
                    var status = answer == null ? PlanStatus.Unknown : answer.Status;
                    if (answer != null && status != PlanStatus.Ok && !string.IsNullOrEmpty(answer.Message))
                        log.Write("status:" + status, "exoserve: " + ContractEnumConverter.Wire(status) + ": " + answer.Message);
                    string unusable = Unusable(answer);
                    if (unusable != null)
                    {
                        LastError = "a " + ContractEnumConverter.Wire(status) + " answer " + unusable + ": not commanded";
                        log.Write("no pressures", "exoserve: " + LastError);
                    }
                    else if (sequence > faultFloor)
                    {
                        plan = answer;
                        // the session's own copy: what it checked is what it commands (the
                        // answer's arrays are the caller's too, through LastAnswer)
                        Array.Copy(answer.PressureA, planA, 4);
                        Array.Copy(answer.PressureB, planB, 4);
                        var led = answer as StreamAnswer;
                        bool ledTo = Rendering && led != null && led.Render != null
                                     && Unusable(led.Render.PlanPressureA, led.Render.PlanPressureB) == null;
                        Array.Copy(ledTo ? led.Render.PlanPressureA : planA, heldA, 4);
                        Array.Copy(ledTo ? led.Render.PlanPressureB : planB, heldB, 4);
                        planAskedAt = sentAt;
                    }
                    break;
                case Outcome.Failed:
                    var e = planning.Error;
                    var refused = e as ExoserveException;
                    if (refused != null && refused.StatusCode >= 400 && refused.StatusCode < 500
                        && refused.StatusCode != 401 && refused.StatusCode != 403
                        && (stream == null || stream.IsOpen))
                    {
                        // The service read the request and said what to fix; the link is fine.
                        // (A refused key is a link failure: it backs off instead of asking
                        // again every frame.)
                        LastError = refused.Detail;
                        log.Write("refused", "exoserve refused the request: " + refused.Detail);
                    }
                    else if (!(e is OperationCanceledException) || !lifetime.IsCancellationRequested)
                        Failed(e, now);
                    break;
            }
        }

        /// <summary>Settings the service's model shows wrong: no plan is asked for again, and
        /// <paramref name="why"/> is LastError and logged.</summary>
        void Refuse(string why)
        {
            refusedSettings = why;
            LastError = why;
            log.Write("settings", "exoserve: " + why);
        }

        /// <summary>Why the answer's pressures may not be commanded (null: they may): fewer
        /// than 4 per side, one not finite, or one outside the supply range [pressureMin,
        /// pressureMax] (1e-6 kPa of rounding allowed).</summary>
        string Unusable(PlanResponse answer)
        {
            return answer == null ? "without 4 pressures per side" : Unusable(answer.PressureA, answer.PressureB);
        }

        string Unusable(double[] pressureA, double[] pressureB)
        {
            if (pressureA == null || pressureB == null || pressureA.Length != 4 || pressureB.Length != 4)
                return "without 4 pressures per side";
            for (int i = 0; i < 8; i++)
            {
                double p = i < 4 ? pressureA[i] : pressureB[i - 4];
                string which = (i < 4 ? "pressure_a[" : "pressure_b[") + (i % 4) + "] = "
                               + p.ToString("R", System.Globalization.CultureInfo.InvariantCulture) + " kPa";
                if (double.IsNaN(p) || double.IsInfinity(p)) return "with " + which + " (not finite)";
                if (p < pressureMin - 1e-6 || p > pressureMax + 1e-6)
                    return "with " + which + ", outside the supply range " + pressureMin + "-" + pressureMax + " kPa";
            }
            return null;
        }

        void Failed(Exception e, double now)
        {
            LastError = e == null ? "unknown failure" : e.Message;
            log.Write("link", "exoserve: no answer (" + LastError + "); retrying with backoff");
            linkUp = false;
            if (stream != null)
            {
                stream.Dispose();
                stream = null;
            }
            double delay = Math.Min(options.ReconnectMaxSeconds, options.ReconnectMinSeconds * Math.Pow(2, failures));
            failures = Math.Min(failures + 1, 30);
            retryAt = now + delay * (0.5 + 0.5 * jitter.NextDouble());
        }

        void Send(PlanRequest request, double now)
        {
            if (refusedSettings != null)
            {
                LastError = refusedSettings;
                return;
            }
            if (planning.Busy || now < retryAt) return;
            if (!(maxRate > 0) || !(pressureMax > 0) || (LeadBounded && !(valveTau > 0)))
            {
                // The valves' rate and the supply range first (once): no plan is commanded
                // without the slew's limit and the range its pressures must be in (and, for a
                // rendering session's lead, without the valves' time constant).
                if (!modelFetch.Busy)
                {
                    var token = lifetime.Token;
                    ConnectAttempts++;
                    modelFetch.TryStart(() => client.ModelAsync(token));
                }
                return;
            }
            if (useStream)
            {
                if (stream == null || !stream.IsOpen)
                {
                    if (stream != null)
                    {
                        Failed(new Exception("the stream closed"), now);
                        return;
                    }
                    if (!connecting.Busy)
                    {
                        var token = lifetime.Token;
                        ConnectAttempts++;
                        connecting.TryStart(() => client.OpenStreamAsync(token));
                    }
                    return;
                }
                // One message in flight: the answer needs no id to be matched (a caller's id is
                // sent as given). The stream plans smooth from its last answer, which a new
                // connection lacks (a reconnect, or a failover to another replica): its first
                // message carries the command as `previous` when the command is a plan's (not
                // Safe: never 0 kPa); every message carries `t`, the session's clock.
                var json = Serialize(request, !streamUsed, true, now);
                var open = stream;
                var cancel = lifetime.Token;
                if (Start(() => Cast(open.PlanJsonAsync(json, cancel)), json, now)) streamUsed = true;
            }
            else
            {
                // Each HTTP plan stands alone: smooth needs the command as `previous` every time
                // (when the command is a plan's; leaving Safe, none: the service plans least
                // pressure instead of the change from 0 kPa).
                var json = Serialize(request, true, false, now);
                var cancel = lifetime.Token;
                Start(() => client.PlanJsonAsync(json, cancel), json, now);
            }
        }

        bool Start(Func<Task<PlanResponse>> start, string json, double now)
        {
            if (!planning.TryStart(start)) return false;
            sequence++;
            sentAt = now;
            Sent++;
            LastSentJson = json;
            return true;
        }

        /// <summary>Whether the command's pressures are a plan's (Plan, Slewing, Hold): what
        /// `previous` may say. Safe and the ramp leaving it are not (never a 0-kPa previous).
        /// </summary>
        bool CommandIsAPlan
        {
            get { return command == CommandKind.Plan || command == CommandKind.Slewing || command == CommandKind.Hold; }
        }

        /// <summary>The request's JSON; with <paramref name="withPrevious"/>, objective smooth,
        /// no Previous of the caller's and a command that is a plan's, the command's pressures go
        /// as `previous`; with <paramref name="withT"/> and no T of the caller's, `t` is the
        /// session's clock (increasing). The caller's object is left as it was.</summary>
        string Serialize(PlanRequest request, bool withPrevious, bool withT, double now)
        {
            // A caller's `render` outside a rendering session is not sent: over the stream it
            // would open one the session does not bound as such (its leads slewed at MaxRate,
            // Hold at the lead), over HTTP /v1/plan refuses it (422). Said once.
            var own = request as StreamRequest;
            RenderFrame dropped = null;
            if (own != null && own.Render != null && !Rendering)
            {
                dropped = own.Render;
                own.Render = null;
                if (!renderSaid)
                {
                    renderSaid = true;
                    log.Write("render", "exoserve: StreamRequest.Render not sent: "
                              + (options.RenderingSession ? "a rendering session needs the stream (UseStream)"
                                                          : "SessionOptions.RenderingSession is off"));
                }
            }
            try
            {
                return Serialized(request, own, withPrevious, withT, now);
            }
            finally
            {
                if (dropped != null) own.Render = dropped;
            }
        }

        string Serialized(PlanRequest request, StreamRequest own, bool withPrevious, bool withT, double now)
        {
            string json;
            if (!withPrevious || request.Objective != Objective.Smooth || request.Previous != null || !CommandIsAPlan)
                json = ExoserveClient.Serialize(request);
            else
            {
                Array.Copy(pressureA, commanded.PressureA, 4);
                Array.Copy(pressureB, commanded.PressureB, 4);
                request.Previous = commanded;
                try
                {
                    json = ExoserveClient.Serialize(request);
                }
                finally
                {
                    request.Previous = null;
                }
            }
            if (!withT || json.Length < 2 || json[0] != '{') return json;
            string head = "";
            if (options.RenderingSession && (own == null || own.Render == null))
                head = "\"render\":{}";  // the rendering session, with what the service estimates
            if (own == null || own.T == null)
            {
                // the service wants t to increase: at least 1 us, or the reading's rounding step
                double t = double.IsNegativeInfinity(lastT) ? now
                    : Math.Max(now, lastT + Math.Max(1e-6, Math.Abs(lastT) * 1e-15));
                lastT = t;
                head = "\"t\":" + t.ToString("R", System.Globalization.CultureInfo.InvariantCulture)
                       + (head.Length > 0 ? "," + head : "");
            }
            if (head.Length == 0) return json;
            return "{" + head + (json.Length > 2 ? "," : "") + json.Substring(1);
        }

        static async Task<PlanResponse> Cast(Task<StreamAnswer> answer)
        {
            return await answer.ConfigureAwait(Continuations.OnContext);
        }

        /// <summary>State, Command and the pressures at <paramref name="now"/>: from the ages
        /// of the latest answer and of the plan, and the time since the last update (the ramp).
        /// </summary>
        void Refresh(double now)
        {
            double dt = double.IsNaN(lastUpdate) ? 0.0 : Math.Max(0.0, now - lastUpdate);
            lastUpdate = now;
            // The valves' model over dt, under the command held since the last update.
            bool modelled = maxRate > 0 && valveTau > 0;
            for (int i = 0; i < 4; i++)
            {
                modelA[i] = modelled ? ValveAfter(modelA[i], pressureA[i], dt, valveTau, maxRate) : pressureA[i];
                modelB[i] = modelled ? ValveAfter(modelB[i], pressureB[i], dt, valveTau, maxRate) : pressureB[i];
            }
            bool fresh = planning.Value != null && now - answerAskedAt <= options.StaleAfterSeconds;
            if (refusedSettings != null)
                state = ConnectionState.Refused;  // (not the link's state: nothing is asked for)
            else if (connecting.Busy || modelFetch.Busy || (!linkUp && failures == 0 && planning.Busy))
                state = ConnectionState.Connecting;
            else if (!linkUp) state = ConnectionState.Disconnected;
            else state = fresh ? ConnectionState.Connected : ConnectionState.Stale;

            double age = plan == null ? double.PositiveInfinity : now - planAskedAt;
            CommandKind kind = plan != null && age <= options.SafeAfterSeconds
                ? (age <= options.StaleAfterSeconds ? CommandKind.Plan : CommandKind.Hold)
                : CommandKind.Safe;
            bool safe = kind == CommandKind.Safe;
            if (safe) leavingSafe = true;
            // MaxRate bounds every kind; the gentle ramp (never faster) is Safe's and leaving it.
            double max = maxRate > 0 ? maxRate : 0.0;  // unknown: no plan yet, only Safe moves
            double gentle = options.SafeRampKPaPerSecond > 0 ? options.SafeRampKPaPerSecond : 0.0;  // NaN: no motion
            if (max > 0) gentle = Math.Min(gentle, max);
            double fullStep = dt > 0 ? max * dt : 0.0;
            double gentleStep = dt > 0 ? gentle * dt : 0.0;
            double step = safe || leavingSafe ? gentleStep : fullStep;
            // Where a plan's kind goes: Plan, the answer; Hold, the plan the held answer led to
            // (in a rendering session not the lead: held past its frame a lead drives the
            // valves past the plan).
            var goalA = kind == CommandKind.Hold ? heldA : planA;
            var goalB = kind == CommandKind.Hold ? heldB : planB;
            if (!safe && leavingSafe)
            {
                // Within one frame of MaxRate of where this kind goes: the ramp is over, follow
                // at MaxRate.
                double gap = 0;
                for (int i = 0; i < 4; i++)
                    gap = Math.Max(gap, Math.Max(Math.Abs(pressureA[i] - goalA[i]), Math.Abs(pressureB[i] - goalB[i])));
                if (gap <= fullStep)
                {
                    leavingSafe = false;
                    step = fullStep;
                }
            }
            bool reached = true;
            if ((kind == CommandKind.Plan || kind == CommandKind.Hold) && !leavingSafe && LeadBounded && modelled)
            {
                // The service's lead, within MaxRate x tau_v of the valves' modelled pressure:
                // that pressure then moves no faster than MaxRate, and a lead passes as it is.
                // So a command steps at most MaxRate x (dt + 2 tau_v) between reads (each within
                // the reach of its model, the model moved at most MaxRate x dt), and not at all
                // without time (dt = 0): a fresh answer collected at the same instant waits.
                double span = max * valveTau;
                for (int i = 0; i < 4; i++)
                {
                    if (dt > 0)
                    {
                        pressureA[i] = Within(goalA[i], modelA[i] - span, modelA[i] + span);
                        pressureB[i] = Within(goalB[i], modelB[i] - span, modelB[i] + span);
                    }
                    reached &= pressureA[i] == goalA[i] && pressureB[i] == goalB[i];
                }
            }
            else
            {
                for (int i = 0; i < 4; i++)
                {
                    double toA = safe ? safePressure : goalA[i];
                    double toB = safe ? safePressure : goalB[i];
                    pressureA[i] = Toward(pressureA[i], toA, step);
                    pressureB[i] = Toward(pressureB[i], toB, step);
                    reached &= pressureA[i] == toA && pressureB[i] == toB;
                }
            }
            if (kind == CommandKind.Plan)
                command = reached ? CommandKind.Plan : leavingSafe ? CommandKind.Ramp : CommandKind.Slewing;
            else command = kind;
        }

        static double Within(double value, double low, double high)
        {
            return value < low ? low : value > high ? high : value;
        }

        /// <summary>A valve's pressure [kPa] dt [s] after <paramref name="p"/> under the held
        /// command <paramref name="c"/> [kPa]: dp/dt = (c - p) / tau, at most rate [kPa/s] either
        /// way, solved exactly (the service's model of the valves, exoserve.planning.render
        /// .valve_response): at the rate while the gap exceeds rate x tau, then the lag.</summary>
        public static double ValveAfter(double p, double c, double dt, double tau, double rate)
        {
            if (!(dt > 0)) return p;
            if (!(tau > 0)) return Toward(p, c, rate * dt);  // no lag: the rate alone
            double e = c - p;
            double size = Math.Abs(e);
            double knee = rate * tau;
            double left;
            if (size <= knee) left = size * Math.Exp(-dt / tau);
            else
            {
                double linear = (size - knee) / rate;  // [s] at the rate
                left = dt <= linear ? size - rate * dt : knee * Math.Exp(-(dt - linear) / tau);
            }
            return c - (e < 0 ? -left : left);
        }

        static double Toward(double value, double goal, double step)
        {
            // (every input is checked finite where it enters; a NaN here would stick for ever)
            if (double.IsNaN(value) || double.IsInfinity(value)) return goal;
            return value > goal ? Math.Max(goal, value - step) : Math.Min(goal, value + step);
        }

        /// <summary>Cancels what is in flight and closes the stream without waiting. The command
        /// then ages as it would without answers: Hold, then Safe and the ramp.</summary>
        public void Dispose()
        {
            lock (gate)
            {
                if (disposed) return;
                disposed = true;
                lifetime.Cancel();
                if (stream != null) stream.Dispose();
                stream = null;
                // A stream still opening (or opened, not yet collected) is closed when it opens.
                connecting.WhenAnswered(opened => opened.Dispose());
            }
        }
    }
}
