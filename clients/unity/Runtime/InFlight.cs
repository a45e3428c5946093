// One request in flight at a time, polled from a frame loop: its latest answer and that
// answer's age. Nothing here blocks or throws into the frame.
using System;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    public sealed class InFlight<T> where T : class
    {
        readonly Func<double> clock;
        Task<T> pending;
        double answeredAt = double.NegativeInfinity;

        /// <param name="clock">seconds, monotonic</param>
        public InFlight(Func<double> clock) { this.clock = clock; }

        /// <summary>The latest answer, or null before the first.</summary>
        public T Value { get; private set; }

        /// <summary>Seconds since the latest answer came; +Infinity before the first.</summary>
        public double Age { get { return clock() - answeredAt; } }

        /// <summary>The latest failure, or null after an answer.</summary>
        public Exception Error { get; private set; }

        /// <summary>A request is running.</summary>
        public bool Busy { get { return pending != null; } }

        /// <summary>Start <paramref name="start"/> unless one is running; false if one is.</summary>
        public bool TryStart(Func<Task<T>> start)
        {
            if (pending != null) return false;
            try
            {
                pending = start();
            }
            catch (Exception e)  // a synchronous failure (a bad request, a disposed client)
            {
                Error = e;
                return false;
            }
            return true;
        }

        /// <summary>Collect a finished request: the answer (true), or its failure in Error (false);
        /// false while it runs or when none was started.</summary>
        public bool Poll()
        {
            if (pending == null || !pending.IsCompleted) return false;
            var done = pending;
            pending = null;
            if (done.Status == TaskStatus.RanToCompletion)
            {
                Value = done.Result;
                answeredAt = clock();
                Error = null;
                return true;
            }
            Error = done.IsCanceled ? new OperationCanceledException() : Unwrap(done.Exception);
            return false;
        }

        /// <summary>Forget a running request: its task may still finish, unseen.</summary>
        public void Drop() { pending = null; }

        static Exception Unwrap(AggregateException e)
        {
            var flat = e.Flatten();
            return flat.InnerExceptions.Count == 1 ? flat.InnerExceptions[0] : flat;
        }
    }
}
