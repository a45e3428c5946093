// The checks of a set of session settings and the pacing of plan requests: plain C# (no
// UnityEngine), used by ExoserveSettings (a ScriptableObject) and ExoserveHaptics, and tested
// outside Unity.
using System;
using System.Collections.Generic;

namespace Exoserve
{
    /// <summary>What is wrong with a set of settings, in words that say what to change. An empty
    /// list: they are usable. The checks keep the session's safety rules meaningful: a plan rate
    /// too low for StaleAfterSeconds would make every plan stale, a ramp rate of 0 would never
    /// reach the safe pressure.</summary>
    public static class SettingsCheck
    {
        /// <summary>The longest SafeAfterSeconds [s]: a plan older than this is not held.
        /// Assumed (a wearer notices a held arm within seconds), not measured.</summary>
        public const double MaxSafeAfterSeconds = 10.0;
        /// <summary>The gentle ramp must cross the supply range within this time [s]
        /// (SafeRampKPaPerSecond >= supply / this). Assumed, not measured.</summary>
        public const double MaxRampSeconds = 10.0;
        /// <summary>The longest valve time constant [s] a rendering session's lead bound takes
        /// (SessionOptions.ValveTimeConstant, or the service's): pneumatic valves lag 10-100 ms;
        /// the lead's reach is MaxRate x this (300 kPa at 3000 kPa/s, half the packaged supply;
        /// at 1 s it would be no bound at all). Assumed, not measured.</summary>
        public const double MaxValveTimeConstant = 0.1;
        /// <summary>The supply [kPa] the ramp's check assumes without PressureMax (the packaged
        /// parameters' 600 kPa); PlanSession checks the ramp again against the service's supply
        /// once fetched.</summary>
        public const double AssumedSupply = 600.0;
        /// <summary>Whether /v1/model's actuator.pressure_min, pressure_max [kPa] are a supply
        /// range a session can command within (0 <= low < high, finite; NaN: missing).</summary>
        public static bool IsSupplyRange(double low, double high)
        {
            return low >= 0 && high > low && !double.IsInfinity(high);
        }

        /// <summary>The longest ReconnectMaxSeconds [s]. Assumed, not measured.</summary>
        public const double MaxReconnectSeconds = 60.0;

        /// <param name="serviceUrl">the service, http:// or https://</param>
        /// <param name="timeoutSeconds">per request [s]</param>
        /// <param name="planRateHz">plans asked per second at most [Hz]; 0: one per frame</param>
        /// <param name="session">the session's settings (staleness [s], ramp [kPa/s], ...)</param>
        /// <param name="apiKey">the key, or null (none)</param>
        public static List<string> Problems(string serviceUrl, double timeoutSeconds, double planRateHz,
                                            SessionOptions session, string apiKey = null)
        {
            var problems = ClientProblems(serviceUrl, apiKey, timeoutSeconds);
            if (session == null)
            {
                problems.Add("the session settings are missing");
                return problems;
            }
            if (double.IsNaN(planRateHz) || planRateHz < 0 || double.IsInfinity(planRateHz))
                problems.Add("planRateHz must be >= 0 Hz (0: a plan per frame)");
            else if (planRateHz > 0 && 1.0 / planRateHz >= session.StaleAfterSeconds)
                problems.Add("planRateHz " + planRateHz + " Hz asks a plan every " + (1.0 / planRateHz).ToString("0.###")
                         + " s, not sooner than StaleAfterSeconds (" + session.StaleAfterSeconds
                         + " s): every plan would be stale; raise it above " + (1.0 / session.StaleAfterSeconds).ToString("0.#") + " Hz");
            problems.AddRange(SessionProblems(session));
            return problems;
        }

        /// <summary>What is wrong with an ExoserveClient's settings (its constructor refuses them
        /// with these words): an http:// or https:// URL without a query or fragment, a key
        /// without control characters (a header value), a finite timeout > 0 s.</summary>
        public static List<string> ClientProblems(string serviceUrl, string apiKey, double timeoutSeconds)
        {
            var problems = new List<string>();
            Uri uri;
            if (string.IsNullOrEmpty(serviceUrl) || !Uri.TryCreate(serviceUrl, UriKind.Absolute, out uri)
                || (uri.Scheme != "http" && uri.Scheme != "https") || !string.IsNullOrEmpty(uri.Query)
                || !string.IsNullOrEmpty(uri.Fragment))
                problems.Add("serviceUrl must be an http:// or https:// URL without ?query or #fragment, "
                             + "e.g. http://192.168.1.20:8000 (got '" + serviceUrl + "')");
            if (!(timeoutSeconds > 0) || !(timeoutSeconds <= MaxTimeoutSeconds))
                problems.Add("timeoutSeconds must be > 0 s and at most " + MaxTimeoutSeconds + " s (0.5 s suits a frame loop)");
            if (apiKey != null)
                foreach (char c in apiKey)
                    if (c < 0x20 || c == 0x7f)
                    {
                        problems.Add("apiKey must have no control characters (line breaks, tabs): it is sent as a header value");
                        break;
                    }
            return problems;
        }

        /// <summary>The longest request timeout [s] a client takes (a day).</summary>
        public const double MaxTimeoutSeconds = 86400.0;

        /// <summary>What is wrong with a session's own settings (PlanSession refuses them with
        /// these words); an empty list: usable.</summary>
        public static List<string> SessionProblems(SessionOptions session)
        {
            var problems = new List<string>();
            if (session == null)
            {
                problems.Add("the session settings are missing");
                return problems;
            }
            if (!(session.StaleAfterSeconds > 0) || double.IsInfinity(session.StaleAfterSeconds))
                problems.Add("StaleAfterSeconds must be a finite time > 0 s");
            // (Infinity passed: the last plan was then held for ever, never Safe)
            if (!(session.SafeAfterSeconds >= session.StaleAfterSeconds) || !(session.SafeAfterSeconds <= MaxSafeAfterSeconds))
                problems.Add("SafeAfterSeconds must be a time >= StaleAfterSeconds and at most " + MaxSafeAfterSeconds
                             + " s: a plan held longer without answers is no plan to follow");
            double supply = session.PressureMax > 0 && !double.IsInfinity(session.PressureMax) ? session.PressureMax : AssumedSupply;
            if (!(session.SafeRampKPaPerSecond >= supply / MaxRampSeconds) || double.IsInfinity(session.SafeRampKPaPerSecond))
                problems.Add("SafeRampKPaPerSecond must be a finite rate of at least " + supply / MaxRampSeconds
                             + " kPa/s (the " + supply + " kPa supply in " + MaxRampSeconds + " s): slower, the command "
                             + "takes longer than that to reach the safe pressure (at 0, never)");
            if (double.IsNaN(session.MaxRate) || double.IsInfinity(session.MaxRate) || session.MaxRate < 0)
                problems.Add("MaxRate must be a finite rate >= 0 kPa/s (0: the service's valve rate from /v1/model)");
            else if (session.MaxRate > 0 && session.MaxRate < supply / MaxRampSeconds)
                problems.Add("MaxRate (" + session.MaxRate + " kPa/s) caps the gentle ramp too: it must be at least "
                             + supply / MaxRampSeconds + " kPa/s (the " + supply + " kPa supply in " + MaxRampSeconds + " s)");
            if (!(session.ValveTimeConstant >= 0 && session.ValveTimeConstant <= MaxValveTimeConstant))
                problems.Add("ValveTimeConstant must be 0 s (the service's, from /v1/model) or a time in (0, "
                             + MaxValveTimeConstant + "] s: the valves' lag that bounds a rendering session's lead");
            if (double.IsNaN(session.SafePressure) || double.IsInfinity(session.SafePressure) || session.SafePressure < 0)
                problems.Add("SafePressure must be a finite pressure >= 0 kPa (0: vented)");
            if (double.IsNaN(session.PressureMax) || double.IsInfinity(session.PressureMax) || session.PressureMax < 0)
                problems.Add("PressureMax must be a finite pressure >= 0 kPa (0: the service's supply pressure from /v1/model)");
            else if (session.PressureMax > 0 && session.SafePressure > session.PressureMax)
                problems.Add("SafePressure (" + session.SafePressure + " kPa) must not be above PressureMax ("
                             + session.PressureMax + " kPa)");
            if (!(session.ReconnectMinSeconds > 0) || !(session.ReconnectMaxSeconds >= session.ReconnectMinSeconds)
                || !(session.ReconnectMaxSeconds <= MaxReconnectSeconds))
                problems.Add("ReconnectMinSeconds must be > 0 s and ReconnectMaxSeconds >= it, at most "
                             + MaxReconnectSeconds + " s");
            if (!(session.LogEverySeconds >= 0) || double.IsInfinity(session.LogEverySeconds))
                problems.Add("LogEverySeconds must be a finite time >= 0 s");
            return problems;
        }
    }

    /// <summary>At most RateHz plan requests a second (0: every frame). Ask Due before a Tick
    /// and call Sent when the session sent one (PlanSession.Sent went up): a frame where the
    /// session could not send (a plan in flight, a backoff) does not use the turn.</summary>
    public sealed class PlanPacer
    {
        double next = double.NegativeInfinity;

        /// <param name="rateHz">requests per second at most [Hz]; 0 or less: no limit</param>
        public PlanPacer(double rateHz) { RateHz = rateHz; }

        public double RateHz { get; private set; }

        /// <summary>Whether a request may go out at <paramref name="now"/> [s].</summary>
        public bool Due(double now) { return !(RateHz > 0) || now >= next; }

        /// <summary>A request went out at <paramref name="now"/> [s]: the next is due a period
        /// later.</summary>
        public void Sent(double now)
        {
            if (RateHz > 0) next = now + 1.0 / RateHz;
        }
    }
}
