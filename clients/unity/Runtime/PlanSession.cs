// A planning link for a frame loop (a MonoBehaviour's Update): one plan in flight at a time over
// the WebSocket stream (HTTP on WebGL, or when asked), reconnection with backoff, a connection
// state, the age of the last answer, and a pressure command that never shows a stale plan as
// fresh: past SafeAfterSeconds without an answer it ramps to a documented safe command.
using System;
using System.Diagnostics;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    /// <summary>Connecting: opening the stream. Connected: answers are fresh. Stale: the link is
    /// up but no answer came for StaleAfterSeconds. Disconnected: no link; retrying with backoff.
    /// </summary>
    public enum ConnectionState
    {
        Disconnected,
        Connecting,
        Connected,
        Stale,
    }

    /// <summary>Where the command's pressures come from. Plan: the last answer, fresh. Hold: the
    /// last answer, older than StaleAfterSeconds. Safe: no answer for SafeAfterSeconds, so the
    /// pressures ramp to SafePressure.</summary>
    public enum CommandKind
    {
        Safe,
        Hold,
        Plan,
    }

    /// <summary>PlanSession's settings; times in seconds, pressures in kPa. The defaults are
    /// assumptions for pneumatic valves at 50-100 Hz, not measured values: set them for the rig.
    /// </summary>
    [Serializable]
    public class SessionOptions
    {
        /// <summary>Answer age after which the state is Stale and the command Hold [s].</summary>
        public double StaleAfterSeconds = 0.25;
        /// <summary>Answer age after which the command ramps to SafePressure [s].</summary>
        public double SafeAfterSeconds = 0.5;
        /// <summary>The safe command: both bundles of every joint at this pressure [kPa]. The
        /// default 0 vents the muscles: the arm goes limp and the wearer's own arm carries it.
        /// </summary>
        public double SafePressure = 0.0;
        /// <summary>How fast the command moves to SafePressure [kPa/s]: no pressure step.</summary>
        public double SafeRampKPaPerSecond = 300.0;
        /// <summary>First reconnect delay [s]; doubles per failure up to ReconnectMaxSeconds, with
        /// jitter (each delay is drawn from [d/2, d]).</summary>
        public double ReconnectMinSeconds = 0.25;
        public double ReconnectMaxSeconds = 5.0;
        /// <summary>At most one log line per kind of trouble per this many seconds [s].</summary>
        public double LogEverySeconds = 5.0;
        /// <summary>Plan over the WebSocket stream (false: over HTTP). Forced false where
        /// the platform has no stream (WebGL).</summary>
        public bool UseStream = true;
    }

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
        readonly bool useStream;
        PlanStream stream;
        double retryAt = double.NegativeInfinity;
        int failures;
        double lastTick = double.NaN;
        bool linkUp;

        /// <summary>The command's pressures [kPa], 4 per side; updated by Tick, read each frame.
        /// They start at SafePressure.</summary>
        public readonly double[] PressureA = new double[4];
        public readonly double[] PressureB = new double[4];

        /// <param name="client">the client: its timeout bounds each plan and each attempt to open
        /// the stream; past it the stream is dropped and reopened (0.5 s suits a frame loop)</param>
        /// <param name="options">settings; null: the defaults</param>
        /// <param name="log">where rate-limited warnings go; null: nowhere</param>
        /// <param name="clock">seconds, monotonic; null: a Stopwatch</param>
        public PlanSession(ExoserveClient client, SessionOptions options = null, Action<string> log = null,
                           Func<double> clock = null)
        {
            this.client = client;
            this.options = options ?? new SessionOptions();
            if (clock == null)
            {
                var watch = Stopwatch.StartNew();
                clock = () => watch.Elapsed.TotalSeconds;
            }
            this.clock = clock;
            this.log = new RateLimitedLog(log, this.options.LogEverySeconds, clock);
            connecting = new InFlight<PlanStream>(clock);
            planning = new InFlight<PlanResponse>(clock);
            useStream = this.options.UseStream && ExoserveClient.StreamSupported;
            for (int i = 0; i < 4; i++) PressureA[i] = PressureB[i] = this.options.SafePressure;
        }

        public ConnectionState State { get; private set; }

        public CommandKind Command { get; private set; }

        /// <summary>The last answer (null before the first); its status is the plan's, so read
        /// Command and State for whether it still holds.</summary>
        public PlanResponse LastAnswer { get { return planning.Value; } }

        /// <summary>Seconds since the last answer; +Infinity before the first.</summary>
        public double AnswerAge { get { return planning.Age; } }

        /// <summary>The last failure's message (a refused request's detail, a timeout), or null.
        /// </summary>
        public string LastError { get; private set; }

        /// <summary>Over the stream (true) or HTTP (false).</summary>
        public bool UsesStream { get { return useStream; } }

        public int Sent { get; private set; }
        public int Answered { get; private set; }
        /// <summary>Streams opened so far (1 + the reconnections).</summary>
        public int Connections { get; private set; }
        public RateLimitedLog Log { get { return log; } }

        /// <summary>Once per frame, from the main thread: collect what finished, reconnect when
        /// due, send <paramref name="request"/> if nothing is in flight (it is serialised here, so
        /// the caller may change it afterwards), and update State, Command and the pressures.
        /// Never throws and never blocks.</summary>
        public void Tick(PlanRequest request)
        {
            if (lifetime.IsCancellationRequested) return;
            double now = clock();
            try
            {
                Collect(now);
                if (request != null) Send(request, now);
            }
            catch (Exception e)  // a bug of ours must not stop the frame loop either
            {
                LastError = e.Message;
                log.Write("tick", "exoserve: " + e);
            }
            UpdateCommand(now);
        }

        void Collect(double now)
        {
            switch (connecting.Poll())
            {
                case Outcome.Answered:
                    stream = connecting.Value;
                    Connections++;
                    linkUp = true;
                    break;
                case Outcome.Failed:
                    Failed(connecting.Error, now);
                    break;
            }
            switch (planning.Poll())
            {
                case Outcome.Answered:
                    Answered++;
                    failures = 0;
                    linkUp = true;
                    LastError = null;
                    if (!string.IsNullOrEmpty(planning.Value.Message) && planning.Value.Status != PlanStatus.Ok)
                        log.Write("status:" + planning.Value.Status,
                                  "exoserve: " + planning.Value.Status + ": " + planning.Value.Message);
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
            if (planning.Busy || now < retryAt) return;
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
                        connecting.TryStart(() => client.OpenStreamAsync(token));
                    }
                    return;
                }
                // One message in flight: the answer needs no id to be matched (a caller's id is
                // sent as given).
                var json = ExoserveClient.Serialize(request);
                var open = stream;
                var cancel = lifetime.Token;
                if (planning.TryStart(() => Cast(open.PlanJsonAsync(json, cancel)))) Sent++;
            }
            else
            {
                var cancel = lifetime.Token;
                if (planning.TryStart(() => client.PlanAsync(request, cancel))) Sent++;
            }
        }

        static async Task<PlanResponse> Cast(Task<StreamAnswer> answer) { return await answer.ConfigureAwait(false); }

        void UpdateCommand(double now)
        {
            double dt = double.IsNaN(lastTick) ? 0.0 : Math.Max(0.0, now - lastTick);
            lastTick = now;
            double age = planning.Age;
            var answer = planning.Value;
            bool fresh = answer != null && age <= options.StaleAfterSeconds;
            if (connecting.Busy || (!linkUp && failures == 0 && planning.Busy)) State = ConnectionState.Connecting;
            else if (!linkUp) State = ConnectionState.Disconnected;
            else State = fresh ? ConnectionState.Connected : ConnectionState.Stale;
            if (answer != null && answer.PressureA != null && age <= options.SafeAfterSeconds)
            {
                Command = fresh ? CommandKind.Plan : CommandKind.Hold;
                Array.Copy(answer.PressureA, PressureA, 4);
                Array.Copy(answer.PressureB, PressureB, 4);
                return;
            }
            Command = CommandKind.Safe;
            double step = options.SafeRampKPaPerSecond * dt;
            for (int i = 0; i < 4; i++)
            {
                PressureA[i] = Toward(PressureA[i], options.SafePressure, step);
                PressureB[i] = Toward(PressureB[i], options.SafePressure, step);
            }
        }

        static double Toward(double value, double goal, double step)
        {
            return value > goal ? Math.Max(goal, value - step) : Math.Min(goal, value + step);
        }

        /// <summary>Cancels what is in flight and closes the stream without waiting.</summary>
        public void Dispose()
        {
            if (lifetime.IsCancellationRequested) return;
            lifetime.Cancel();
            if (stream != null) stream.Dispose();
            stream = null;
            lifetime.Dispose();
        }
    }
}
