// "Can this project reach the service?": the service's health, whether it takes the key, its
// model (the arm asked for, the valve rate the session slews at) and the round-trip time. Plain
// C#, stepped from the main thread (one request at a time, each started by Step: UnityWebRequest
// wants the main thread), so the Editor's Window > Exoserve > Test connection and a console
// program run the same code.
using System;
using System.Collections.Generic;
using System.Diagnostics;
using System.Globalization;
using System.Linq;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    /// <summary>One check's result.</summary>
    public enum CheckOutcome
    {
        Pending,
        Passed,
        Failed,
    }

    /// <summary>One line of the report: what was checked, its outcome, and what it found or what
    /// to fix.</summary>
    public sealed class CheckItem
    {
        public readonly string Name;
        public CheckOutcome Outcome { get; internal set; }
        public string Detail { get; internal set; }

        internal CheckItem(string name)
        {
            Name = name;
            Detail = "not checked yet";
        }

        internal void Set(CheckOutcome outcome, string detail)
        {
            Outcome = outcome;
            Detail = detail;
        }

        public override string ToString()
        {
            return Name + ": " + (Outcome == CheckOutcome.Passed ? "ok" : Outcome == CheckOutcome.Failed ? "FAILED" : "...")
                   + " - " + Detail;
        }
    }

    /// <summary>Checks a service as a session would use it: GET /v1/health a few times (the
    /// round-trip time [ms], median and worst), then GET /v1/model, which needs the key when the
    /// service has one (the key), and gives the model (its arms, the valve rate). Call Step
    /// from the main thread (every Editor update, or every frame) until Done; it never throws
    /// and never blocks.</summary>
    public sealed class ConnectionCheck : IDisposable
    {
        readonly ExoserveClient client;
        readonly Arm arm;
        readonly int pings;
        readonly Stopwatch watch = Stopwatch.StartNew();
        readonly CancellationTokenSource lifetime = new CancellationTokenSource();
        readonly List<double> roundTrips = new List<double>();
        Task<Health> health;
        Task<ModelInfo> model;
        double sentAt, answeredAt;
        Health healthy;

        public readonly CheckItem Health = new CheckItem("health");
        public readonly CheckItem Key = new CheckItem("key");
        public readonly CheckItem Model = new CheckItem("model");

        /// <param name="client">the client to check (its URL, key and timeout)</param>
        /// <param name="arm">the arm the project plans for: the model must have it</param>
        /// <param name="pings">health requests timed, at least 1</param>
        public ConnectionCheck(ExoserveClient client, Arm arm = Arm.Right, int pings = 5)
        {
            if (client == null) throw new ArgumentNullException("client");
            this.client = client;
            this.arm = arm;
            this.pings = Math.Max(1, pings);
        }

        /// <summary>Every check has passed or failed.</summary>
        public bool Done
        {
            get { return new[] { Health, Key, Model }.All(i => i.Outcome != CheckOutcome.Pending); }
        }

        /// <summary>Every check passed.</summary>
        public bool Passed
        {
            get { return new[] { Health, Key, Model }.All(i => i.Outcome == CheckOutcome.Passed); }
        }

        /// <summary>The health requests' round-trip times so far [ms].</summary>
        public IList<double> RoundTripsMs { get { return roundTrips.AsReadOnly(); } }

        /// <summary>The median round trip [ms]; NaN before the first.</summary>
        public double RoundTripMedianMs
        {
            get
            {
                if (roundTrips.Count == 0) return double.NaN;
                var sorted = roundTrips.OrderBy(x => x).ToList();
                int n = sorted.Count;
                return n % 2 == 1 ? sorted[n / 2] : 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]);
            }
        }

        /// <summary>The worst round trip [ms]; NaN before the first.</summary>
        public double RoundTripMaxMs { get { return roundTrips.Count == 0 ? double.NaN : roundTrips.Max(); } }

        /// <summary>Collect what finished and start the next request. Main thread.</summary>
        public void Step()
        {
            try
            {
                Advance();
            }
            catch (Exception e)  // a bug of ours must not break the window
            {
                foreach (var item in new[] { Health, Key, Model })
                    if (item.Outcome == CheckOutcome.Pending) item.Set(CheckOutcome.Failed, "check failed: " + e.Message);
            }
        }

        void Advance()
        {
            if (Done) return;
            if (health == null && healthy == null)
            {
                Start(ref health, c => client.HealthAsync(c));
                return;
            }
            if (health != null)
            {
                if (!health.IsCompleted) return;
                var failure = Failure(health);
                if (failure != null)
                {
                    Health.Set(CheckOutcome.Failed, Explain(failure) + " (GET " + client.BaseUrl + "/v1/health)");
                    Key.Set(CheckOutcome.Failed, "not checked: the service did not answer");
                    Model.Set(CheckOutcome.Failed, "not checked: the service did not answer");
                    return;
                }
                roundTrips.Add(1000.0 * (answeredAt - sentAt));
                healthy = health.Result;
                health = null;
                if (roundTrips.Count < pings)
                {
                    Start(ref health, c => client.HealthAsync(c));
                    return;
                }
                Health.Set(healthy.Status == "ok" ? CheckOutcome.Passed : CheckOutcome.Failed,
                           "status " + healthy.Status + ", version " + healthy.Version + "; round trip "
                           + Ms(RoundTripMedianMs) + " median, " + Ms(RoundTripMaxMs) + " worst of " + roundTrips.Count);
                Start(ref model, c => client.ModelAsync(c));
                return;
            }
            if (model == null || !model.IsCompleted) return;
            var error = Failure(model);
            var refused = error as ExoserveException;
            if (refused != null && (refused.StatusCode == 401 || refused.StatusCode == 403))
            {
                Key.Set(CheckOutcome.Failed, "the service refused the key (" + refused.StatusCode + ": " + refused.Detail
                                             + "): set the API key to the service's --api-key (EXOSERVE_API_KEY)");
                Model.Set(CheckOutcome.Failed, "not checked: the key was refused");
                return;
            }
            if (error != null)
            {
                Key.Set(CheckOutcome.Failed, "not checked: GET /v1/model failed");
                Model.Set(CheckOutcome.Failed, Explain(error) + " (GET " + client.BaseUrl + "/v1/model)");
                return;
            }
            Key.Set(CheckOutcome.Passed, client.HasApiKey ? "accepted" : "none sent, none needed");
            Model.Set(CheckOutcome.Passed, "");
            var m = model.Result;
            var problems = new List<string>();
            var arms = m.Arms == null ? new List<string>() : m.Arms.Select(a => a.Name).ToList();
            var wanted = ContractEnumConverter.Wire(arm);
            if (!arms.Contains(wanted)) problems.Add("the model has no arm '" + wanted + "' (it has " + string.Join(", ", arms) + ")");
            double rate = m.Actuator == null ? double.NaN : m.Actuator.ValveMaxRate;
            if (!(rate > 0) || double.IsInfinity(rate)) problems.Add("no valve rate (actuator.valve_max_rate): set SessionOptions.MaxRate");
            double low = m.Actuator == null ? double.NaN : m.Actuator.PressureMin;
            double high = m.Actuator == null ? double.NaN : m.Actuator.PressureMax;
            // the session's own rule (PlanSession): without it no plan is commanded
            if (!SettingsCheck.IsSupplyRange(low, high))
                problems.Add("no supply range (actuator.pressure_min, pressure_max): set SessionOptions.PressureMax");
            if (healthy.ParametersSha256 != m.ParametersSha256)
                problems.Add("its parameters differ from the health answer's (two services behind one address?)");
            var found = m.Name + " " + m.Version + ", arms " + string.Join(", ", arms) + ", valve rate "
                        + rate.ToString("0.#", CultureInfo.InvariantCulture) + " kPa/s, supply "
                        + low.ToString("0.#", CultureInfo.InvariantCulture) + "-"
                        + high.ToString("0.#", CultureInfo.InvariantCulture) + " kPa";
            Model.Set(problems.Count == 0 ? CheckOutcome.Passed : CheckOutcome.Failed,
                      problems.Count == 0 ? found : found + ": " + string.Join("; ", problems));
        }

        void Start<T>(ref Task<T> slot, Func<CancellationToken, Task<T>> call)
        {
            sentAt = watch.Elapsed.TotalSeconds;
            slot = Timed(call(lifetime.Token));
        }

        /// <summary>The answer, once answeredAt says when it came.</summary>
        async Task<T> Timed<T>(Task<T> work)
        {
            try
            {
                return await work.ConfigureAwait(Continuations.OnContext);
            }
            finally
            {
                answeredAt = watch.Elapsed.TotalSeconds;
            }
        }

        static Exception Failure(Task t)
        {
            if (t.IsCanceled) return new OperationCanceledException("cancelled");
            return t.IsFaulted ? t.Exception.InnerException : null;
        }

        static string Explain(Exception e)
        {
            var x = e as ExoserveException;
            if (e is TimeoutException) return "no answer in time: is the address right, and the service running? (" + e.Message + ")";
            if (x != null && x.StatusCode == 0 && x.Detail != null && x.Detail.StartsWith("the answer is not exoserve's JSON"))
                return "something answered that is not exoserve (a proxy, another server?): " + x.Detail;
            if (x != null && x.StatusCode == 0)
                return "no answer: is the service running at this address, and reachable from here? (" + x.Detail + ")";
            return e.Message;
        }

        static string Ms(double ms) { return ms.ToString("0.0", CultureInfo.InvariantCulture) + " ms"; }

        /// <summary>The report, one line per check.</summary>
        public IEnumerable<string> Lines() { return new[] { Health, Key, Model }.Select(i => i.ToString()); }

        /// <summary>Cancels what is in flight.</summary>
        public void Dispose() { lifetime.Cancel(); }
    }
}
