// A log that says each kind of trouble at most once per interval, with a count of what it held
// back: a service that is down for a minute gives a handful of lines, not one per frame.
using System;
using System.Collections.Generic;

namespace Exoserve
{
    public sealed class RateLimitedLog
    {
        readonly Action<string> sink;
        readonly double everySeconds;
        readonly Func<double> clock;
        readonly Dictionary<string, double> lastAt = new Dictionary<string, double>();
        readonly Dictionary<string, int> held = new Dictionary<string, int>();

        /// <param name="sink">where lines go (Unity: Debug.LogWarning)</param>
        /// <param name="everySeconds">at most one line per key per this many seconds [s]</param>
        /// <param name="clock">seconds, monotonic</param>
        public RateLimitedLog(Action<string> sink, double everySeconds, Func<double> clock)
        {
            this.sink = sink;
            this.everySeconds = everySeconds;
            this.clock = clock;
        }

        /// <summary>Lines written so far.</summary>
        public int Written { get; private set; }

        /// <summary>Lines held back so far.</summary>
        public int Suppressed { get; private set; }

        /// <summary>Kinds of trouble (keys) written so far.</summary>
        public int Keys { get { return lastAt.Count; } }

        /// <summary>Write <paramref name="message"/> unless a line of the same key went out less
        /// than the interval ago; then count it, and name the count in the next line.</summary>
        public void Write(string key, string message)
        {
            double now = clock();
            double last;
            if (lastAt.TryGetValue(key, out last) && now - last < everySeconds)
            {
                int n;
                held.TryGetValue(key, out n);
                held[key] = n + 1;
                Suppressed++;
                return;
            }
            int before;
            held.TryGetValue(key, out before);
            held[key] = 0;
            lastAt[key] = now;
            Written++;
            if (sink != null)
                sink(before == 0 ? message
                                 : message + " (" + before + " more like this in the last "
                                   + Math.Round(now - last, 1) + " s)");
        }
    }
}
