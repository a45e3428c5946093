// A PlanSession on a clock of the test's own and an HTTP transport that answers when the test
// says so: the session's logic (ramp, staleness, statuses) checked exactly, without a service,
// a network or the wall clock. Plain C#: no UnityEngine, so the same tests run in Unity's Test
// Runner and, outside Unity, under Mono (tests/test_unity_package.py).
using System;
using System.Collections.Generic;
using System.Threading;
using System.Threading.Tasks;
using Newtonsoft.Json;

namespace Exoserve.Tests
{
    /// <summary>One exchange the session started; the test answers it, refuses it, or not.</summary>
    public sealed class PendingExchange
    {
        public string Url, Body;
        public readonly TaskCompletionSource<HttpAnswer> Done = new TaskCompletionSource<HttpAnswer>();

        public void Answer(string json) { Done.TrySetResult(new HttpAnswer(200, json)); }

        public void Refuse(int code, string detail)
        {
            Done.TrySetResult(new HttpAnswer(code, JsonConvert.SerializeObject(new Dictionary<string, object> { { "detail", detail } })));
        }

        public void Fail(string why) { Done.TrySetException(new ExoserveException(0, why)); }
    }

    /// <summary>An IHttpTransport whose exchanges wait for the test.</summary>
    public sealed class TestTransport : IHttpTransport
    {
        public readonly List<PendingExchange> Sent = new List<PendingExchange>();

        public Task<HttpAnswer> SendAsync(string method, string url, string jsonBody, IDictionary<string, string> headers,
                                          TimeSpan timeout, CancellationToken cancel)
        {
            var e = new PendingExchange { Url = url, Body = jsonBody };
            cancel.Register(() => e.Done.TrySetCanceled());
            Sent.Add(e);
            return e.Done.Task;
        }

        public PendingExchange Last { get { return Sent[Sent.Count - 1]; } }

        public void Dispose() { }
    }

    /// <summary>A stream socket that opens when the test says so and answers every message
    /// with Reply; it records the URL it was asked to open and the messages sent.</summary>
    public sealed class TestSocket : IStreamSocket
    {
        public Uri Uri;
        public readonly TaskCompletionSource<bool> Opened = new TaskCompletionSource<bool>();
        public readonly List<string> Messages = new List<string>();
        public string Reply = "{\"status\": \"ok\", \"stiffness_model\": \"full\"}";
        public bool Disposed;

        public bool IsOpen { get { return Opened.Task.IsCompleted && !Disposed; } }

        public Task ConnectAsync(Uri uri, string apiKey, TimeSpan timeout, CancellationToken cancel)
        {
            Uri = uri;
            return Opened.Task;
        }

        public Task<string> ExchangeAsync(string text, TimeSpan timeout, CancellationToken cancel)
        {
            Messages.Add(text);
            return Task.FromResult(Reply);
        }

        public void Dispose() { Disposed = true; }
    }

    /// <summary>A session over HTTP on TestTransport and a clock the test moves (Now [s]).</summary>
    public sealed class TestRig : IDisposable
    {
        public double Now;
        public readonly TestTransport Http = new TestTransport();
        public readonly List<string> Log = new List<string>();
        public readonly PlanSession Session;
        public readonly SessionOptions Options;
        public readonly PlanRequest Request = new PlanRequest
        {
            Q = new[] { 0.7, 0.26, 0.78, 0.17 },
            Target = new BandTarget { Anchor = new[] { 0.25, -0.75, 0.35 }, Stiffness = 90 },
            Objective = Objective.MinPressure,
        };
        public readonly double[] A = new double[4], B = new double[4];

        public TestRig(SessionOptions options = null)
        {
            Options = options ?? new SessionOptions();
            Options.UseStream = false;
            // The valves' rate as the packaged parameters give it; a rig with MaxRate 0 fetches it
            // from GET /v1/model (the test answers that exchange).
            if (options == null)
            {
                Options.MaxRate = 3000;
                Options.SafeRampKPaPerSecond = 300;  // half the default: the tests' numbers use it
            }
            // A rig given the valves' rate is given the packaged supply (600 kPa) too, so it plans
            // without GET /v1/model; a rig with MaxRate 0 fetches both.
            if (Options.MaxRate > 0 && Options.PressureMax == 0) Options.PressureMax = 600;
            var client = new ExoserveClient("http://test.invalid", null, 0.5, Http);
            Session = new PlanSession(client, Options, Log.Add, () => Now);
        }

        /// <summary>The command now (its pressures into A and B).</summary>
        public CommandKind Read() { return Session.ReadCommand(A, B); }

        /// <summary>A plan answer's JSON: status, pressures [kPa] (null: none), a stiffness.</summary>
        public static string Answer(string status, double[] a, double[] b)
        {
            var body = new Dictionary<string, object> { { "status", status }, { "stiffness_model", "full" } };
            if (a != null) body["pressure_a"] = a;
            if (b != null) body["pressure_b"] = b;
            return JsonConvert.SerializeObject(body);
        }

        /// <summary>Tick, answer what went out with (a, b), advance dt [s], tick again.</summary>
        public void Step(double[] a, double[] b, double dt, string status = "ok")
        {
            Session.Tick(Request);
            if (Http.Sent.Count > 0 && !Http.Last.Done.Task.IsCompleted) Http.Last.Answer(Answer(status, a, b));
            Now += dt;
            Session.Tick(Request);
        }

        /// <summary>The largest pressure [kPa] of the command now.</summary>
        public double Max()
        {
            Read();
            double m = double.NegativeInfinity;
            for (int i = 0; i < 4; i++) m = Math.Max(m, Math.Max(A[i], B[i]));
            return m;
        }

        public void Dispose() { Session.Dispose(); }
    }
}
